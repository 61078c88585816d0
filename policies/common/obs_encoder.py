"""The shared conditioning of LDP and DP: image history per camera (one ResNet-18-GN each),
proprioceptive history and goal pose, normalized and concatenated into one global vector."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from policies.common.dataset import GOAL_DIM, PROPRIO_DIM
from policies.common.normalize import Normalizer
from policies.common.vision import ResNet18GN

CAMERAS = ("front_camera", "hand_camera")


@dataclass
class ObsConfig:
    cameras: tuple[str, ...] = CAMERAS
    image_size: int = 128
    use_depth: bool = True
    n_obs_steps: int = 4  # image frames
    proprio_history: int = 20  # proprioceptive steps (the paper's ablation: 4, 12, 20)
    vision_width: int = 64  # ResNet-18 base width (64 = standard)
    vision_feature_dim: int = 512
    num_keypoints: int = 32

    def validate(self) -> None:
        unknown = [c for c in self.cameras if c not in CAMERAS]
        if unknown or not self.cameras:
            raise ValueError(f"cameras {list(self.cameras)} invalid; valid: {list(CAMERAS)}")
        for name in ("image_size", "n_obs_steps", "proprio_history", "vision_width"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")


class ObsEncoder(nn.Module):
    def __init__(self, cfg: ObsConfig) -> None:
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        channels = 4 if cfg.use_depth else 3
        self.vision = nn.ModuleDict({
            cam: ResNet18GN(channels, cfg.vision_width, cfg.vision_feature_dim, cfg.num_keypoints)
            for cam in cfg.cameras})
        self.proprio_norm = Normalizer(PROPRIO_DIM)
        self.goal_norm = Normalizer(GOAL_DIM)
        self.out_dim = (len(cfg.cameras) * cfg.n_obs_steps * cfg.vision_feature_dim
                        + cfg.proprio_history * PROPRIO_DIM + GOAL_DIM)

    def fit(self, proprio: torch.Tensor, goal: torch.Tensor) -> None:
        self.proprio_norm.fit(proprio)
        self.goal_norm.fit(goal)

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        feats = []
        for cam, net in self.vision.items():
            images = batch[f"image.{cam}"]  # (B, n_obs, C, S, S)
            b, n = images.shape[:2]
            feats.append(net(images.flatten(0, 1)).reshape(b, n * net.feature_dim))
        feats.append(self.proprio_norm.normalize(batch["proprio"]).flatten(1))
        feats.append(self.goal_norm.normalize(batch["goal"]))
        return torch.cat(feats, dim=-1)
