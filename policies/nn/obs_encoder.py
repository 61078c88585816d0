"""The shared conditioning of LDP and DP: image history per camera (one ResNet-18-GN each),
proprioceptive history and the goal, normalized and concatenated into one global vector.

The goal is either the keyframe pose (``goal_source="keyframe"``: the hierarchical system,
where the high-level policy or the oracle supplies it) or the language instruction
(``goal_source="instruction"``: the flat "LDP-only" ablation of the paper's Table III, a
learned embedding of the instruction's token ids, since no pretrained text encoder can be
downloaded here)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Literal

import torch
from torch import nn

from policies.data.action_repr import to_goal_frame
from policies.data.dataset import GOAL_DIM, PROPRIO_DIM
from policies.nn.normalize import Normalizer
from policies.nn.vision import ResNet18GN

CAMERAS = ("front_camera", "hand_camera")
GOAL_SOURCES = ("keyframe", "instruction")


@dataclass
class ObsConfig:
    cameras: tuple[str, ...] = CAMERAS
    input_size: int = 128  # network image input (px, square); camera frames are resized to it
    use_depth: bool = True
    n_obs_steps: int = 4  # image frames
    proprio_history: int = 20  # proprioceptive steps (the paper's ablation: 4, 12, 20)
    vision_width: int = 64  # ResNet-18 base width (64 = standard)
    vision_feature_dim: int = 512
    num_keypoints: int = 32
    # What the policy is told to do: the keyframe goal pose, or the instruction (LDP-only).
    goal_source: Literal["keyframe", "instruction"] = "keyframe"
    instruction_dim: int = 64  # width of the pooled instruction embedding
    # Also the goal relative to the current TCP pose (goal minus pose, 9-D): "how far, which
    # way" directly, instead of two absolute poses the network must subtract itself.
    goal_delta: bool = False
    # Old field name -> new, for configs saved before a rename (``checkpoint.from_dict``).
    RENAMED_FIELDS: ClassVar[dict[str, str]] = {"image_size": "input_size"}

    def validate(self) -> None:
        if self.goal_source not in GOAL_SOURCES:
            raise ValueError(f"goal_source {self.goal_source!r} invalid; valid: "
                             f"{list(GOAL_SOURCES)}")
        unknown = [c for c in self.cameras if c not in CAMERAS]
        if unknown:
            # No cameras is valid: proprioception and the goal alone.
            raise ValueError(f"cameras {list(self.cameras)} invalid; valid: a subset of "
                             f"{list(CAMERAS)}")
        for name in ("input_size", "n_obs_steps", "proprio_history", "vision_width",
                     "instruction_dim"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")


def cpu_obs() -> ObsConfig:
    """Both cameras at 64x64, a quarter-width ResNet-18 (the CPU presets)."""
    return ObsConfig(input_size=64, n_obs_steps=4, vision_width=16, vision_feature_dim=64,
                     num_keypoints=16)


def proprio_obs() -> ObsConfig:
    """No cameras: proprioceptive history, the goal and the goal relative to the hand."""
    return ObsConfig(cameras=(), input_size=64, n_obs_steps=1, goal_delta=True)


class InstructionEncoder(nn.Module):
    """Token embeddings plus learned positions, mean-pooled over the non-padding tokens, then
    an MLP. Positions keep some word order ("put the ... on the red platform"); the
    vocabulary is closed (fmb_tasks.language), so the embedding table covers every word."""

    def __init__(self, dim: int) -> None:
        # Imported here: the fmb_tasks package registers the ManiSkill envs on import, which
        # the pose-conditioned models (and bench_inference) need not pay for.
        from fmb_tasks.language import MAX_TOKENS, PAD_ID, vocabulary

        super().__init__()
        self.dim, self.max_tokens, self.pad_id = dim, MAX_TOKENS, PAD_ID
        self.embed = nn.Embedding(len(vocabulary()), dim, padding_idx=PAD_ID)
        self.pos = nn.Parameter(torch.zeros(MAX_TOKENS, dim))
        nn.init.normal_(self.pos, std=0.02)
        self.mlp = nn.Sequential(nn.Linear(dim, dim), nn.Mish(), nn.Linear(dim, dim))

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        tokens = tokens.long()
        if tokens.dim() != 2 or tokens.shape[1] > self.max_tokens:
            raise ValueError(f"instruction_tokens must be (B, <= {self.max_tokens}), got "
                             f"{tuple(tokens.shape)}")
        mask = (tokens != self.pad_id).unsqueeze(-1).float()
        x = self.embed(tokens) + self.pos[: tokens.shape[1]]
        # An empty instruction pools to zeros rather than dividing by zero.
        pooled = (x * mask).sum(1) / mask.sum(1).clamp(min=1.0)
        return self.mlp(pooled)


class ObsEncoder(nn.Module):
    """``goal_frame``: the proprioceptive TCP poses enter in the goal's frame (the model acts
    in that frame, see ``policies.data.action_repr.ACTION_FRAMES``)."""

    def __init__(self, cfg: ObsConfig, goal_frame: bool = False) -> None:
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        self.goal_frame = goal_frame
        channels = 4 if cfg.use_depth else 3
        self.vision = nn.ModuleDict({
            cam: ResNet18GN(channels, cfg.vision_width, cfg.vision_feature_dim, cfg.num_keypoints)
            for cam in cfg.cameras})
        self.proprio_norm = Normalizer(PROPRIO_DIM)
        # Kept in both modes (fitted from the demos' goals either way) so that checkpoints of
        # the two variants share one state-dict layout apart from the instruction encoder.
        self.goal_norm = Normalizer(GOAL_DIM)
        self.instruction = (InstructionEncoder(cfg.instruction_dim)
                            if cfg.goal_source == "instruction" else None)
        self.use_goal_delta = cfg.goal_delta and self.instruction is None
        self.goal_delta_norm = Normalizer(GOAL_DIM) if self.use_goal_delta else None
        goal_dim = cfg.instruction_dim if self.instruction is not None else GOAL_DIM
        goal_dim += GOAL_DIM if self.use_goal_delta else 0
        self.out_dim = (len(cfg.cameras) * cfg.n_obs_steps * cfg.vision_feature_dim
                        + cfg.proprio_history * PROPRIO_DIM + goal_dim)

    def fit(self, proprio: torch.Tensor, goal: torch.Tensor) -> None:
        """Statistics from ``proprio`` (N, PROPRIO_DIM) per step, or (N, history, PROPRIO_DIM)
        with the current step last, and the matching ``goal`` (N, GOAL_DIM)."""
        self.proprio_norm.fit(self._proprio_in_frame(proprio, goal))
        self.goal_norm.fit(goal)
        if self.goal_delta_norm is not None:
            current = proprio[:, -1] if proprio.dim() == 3 else proprio
            self.goal_delta_norm.fit(goal - current[:, :GOAL_DIM])

    def _proprio_in_frame(self, proprio: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        # The proprio's first GOAL_DIM entries are the TCP pose (9-D); the rest stay as they are.
        return to_goal_frame(proprio, goal) if self.goal_frame else proprio

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        feats = []
        for cam, net in self.vision.items():
            images = batch[f"image.{cam}"]  # (B, n_obs, C, S, S)
            b, n = images.shape[:2]
            feats.append(net(images.flatten(0, 1)).reshape(b, n * net.feature_dim))
        proprio = batch["proprio"]
        if self.goal_frame:
            proprio = self._proprio_in_frame(proprio, batch["goal"])
        feats.append(self.proprio_norm.normalize(proprio).flatten(1))
        if self.instruction is None:
            feats.append(self.goal_norm.normalize(batch["goal"]))
            if self.goal_delta_norm is not None:
                # The proprio's first GOAL_DIM entries are the current TCP pose (9-D).
                current = batch["proprio"][:, -1, :GOAL_DIM]
                feats.append(self.goal_delta_norm.normalize(batch["goal"] - current))
        else:
            if "instruction_tokens" not in batch:
                raise ValueError("this policy is conditioned on the instruction "
                                 "(goal_source='instruction'): the batch needs "
                                 "'instruction_tokens' (B, L) token ids")
            feats.append(self.instruction(batch["instruction_tokens"].to(feats[-1].device)))
        return torch.cat(feats, dim=-1)
