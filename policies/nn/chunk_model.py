"""The part LDP and DP share: observation conditioning, a FiLM 1D U-Net noise predictor and
DDPM training / DDIM sampling of a (L, D) target. Subclasses say what the target is."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from policies.data.action_repr import check_action_frame, from_goal_frame, to_goal_frame
from policies.data.dataset import Episode, action_chunks
from policies.nn.diffusion import NoiseScheduler
from policies.nn.obs_encoder import ObsConfig, ObsEncoder
from policies.nn.unet1d import ConditionalUnet1D


@dataclass
class DiffusionConfig:
    num_train_steps: int = 100  # DDPM steps
    num_inference_steps: int = 100  # DDIM steps at run time (<= num_train_steps)
    down_dims: tuple[int, ...] = (512, 1024, 2048)
    step_embed_dim: int = 256
    kernel_size: int = 5
    n_groups: int = 8


def small_diffusion() -> DiffusionConfig:
    """The CPU presets' denoiser: a small U-Net, 10 DDIM steps at run time."""
    return DiffusionConfig(num_inference_steps=10, down_dims=(64, 128, 256), step_embed_dim=64)


class ChunkDiffusionModel(nn.Module):
    policy_type = ""

    def __init__(self, obs_cfg: ObsConfig, diff_cfg: DiffusionConfig, target_len: int,
                 target_dim: int, horizon: int, action_offset: int,
                 clip_sample: float | None, action_frame: str = "world") -> None:
        super().__init__()
        check_action_frame(action_frame)
        if action_frame == "goal" and obs_cfg.goal_source != "keyframe":
            raise ValueError(f"action_frame 'goal' needs a goal pose (goal_source 'keyframe'), "
                             f"got goal_source {obs_cfg.goal_source!r}; use action_frame "
                             f"'world' for the instruction-conditioned policy")
        self.obs_cfg, self.diff_cfg = obs_cfg, diff_cfg
        self.target_shape = (target_len, target_dim)
        self.horizon, self.action_offset = horizon, action_offset
        self.action_frame = action_frame
        self.obs_encoder = ObsEncoder(obs_cfg, goal_frame=action_frame == "goal")
        self.unet = ConditionalUnet1D(target_dim, self.obs_encoder.out_dim, diff_cfg.down_dims,
                                      diff_cfg.step_embed_dim, diff_cfg.kernel_size,
                                      diff_cfg.n_groups)
        self.scheduler = NoiseScheduler(diff_cfg.num_train_steps, clip_sample)
        self.scheduler.ddim_timesteps(diff_cfg.num_inference_steps)  # validates the count
        self._frozen_unets: dict[tuple, torch.jit.ScriptModule] | None = None

    # -- what is diffused ---------------------------------------------------------------
    def encode_target(self, actions: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def decode_target(self, x: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def fit_target_stats(self, chunks: torch.Tensor) -> None:
        raise NotImplementedError

    # -- shared -------------------------------------------------------------------------
    def fit(self, episodes: list[Episode]) -> None:
        """Normalization statistics from the training demos (before training)."""
        self.obs_encoder.fit(torch.cat([e.proprio for e in episodes]),
                             torch.cat([e.goal for e in episodes]))
        self.fit_target_stats(action_chunks(episodes, self.horizon, self.action_frame))

    def _to_model_frame(self, actions: torch.Tensor, batch: dict[str, torch.Tensor]
                        ) -> torch.Tensor:
        return to_goal_frame(actions, batch["goal"]) if self.action_frame == "goal" else actions

    def _to_world_frame(self, actions: torch.Tensor, batch: dict[str, torch.Tensor]
                        ) -> torch.Tensor:
        return (from_goal_frame(actions, batch["goal"]) if self.action_frame == "goal"
                else actions)

    def _eps(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        if self._frozen_unets is None or torch.is_grad_enabled():
            return self.unet(x, t, cond)
        key = (tuple(x.shape), tuple(cond.shape), x.device.type)
        if key not in self._frozen_unets:
            with warnings.catch_warnings():
                # The U-Net's shape checks read tensor sizes as Python values: constants of a
                # graph traced for one input shape, which is what the cache key is.
                warnings.simplefilter("ignore", torch.jit.TracerWarning)
                warnings.simplefilter("ignore", DeprecationWarning)
                traced = torch.jit.trace(self.unet.eval(), (x, t, cond), check_trace=False)
                self._frozen_unets[key] = torch.jit.freeze(traced)
        return self._frozen_unets[key](x, t, cond)

    def freeze_for_inference(self) -> None:
        """Run the noise predictor as a frozen TorchScript graph from now on (one per input
        shape, traced at its first call): the same arithmetic without the per-module Python
        dispatch, which dominates at batch 1 on a CPU. Only for a model whose weights no
        longer change (an evaluated checkpoint); training and gradients use the module."""
        self.eval()
        self._frozen_unets = {}

    def compute_loss(self, batch: dict[str, torch.Tensor],
                     generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        with torch.no_grad():
            x0 = self.encode_target(self._to_model_frame(batch["actions"], batch))
        cond = self.obs_encoder(batch)
        noise = torch.randn(x0.shape, generator=generator, device=x0.device)
        t = torch.randint(0, self.scheduler.num_train_steps, (x0.shape[0],),
                          generator=generator, device=x0.device)
        pred = self.unet(self.scheduler.add_noise(x0, noise, t), t, cond)
        loss = F.mse_loss(pred, noise)
        return {"loss": loss}

    @torch.no_grad()
    def predict_chunk(self, batch: dict[str, torch.Tensor],
                      generator: torch.Generator | None = None,
                      num_inference_steps: int | None = None) -> torch.Tensor:
        """(B, horizon, 10) world-frame actions (rotation not yet re-orthonormalized)."""
        cond = self.obs_encoder(batch)
        steps = num_inference_steps or self.diff_cfg.num_inference_steps
        x = self.scheduler.ddim_sample(self._eps, (cond.shape[0], *self.target_shape), cond,
                                       steps, generator=generator, device=cond.device)
        return self._to_world_frame(self.decode_target(x), batch)
