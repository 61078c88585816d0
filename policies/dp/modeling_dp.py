"""The raw-action Diffusion Policy baseline: DDPM over normalized (32, 10) action chunks."""

from __future__ import annotations

import torch

from policies.data.action_repr import ACTION_DIM
from policies.dp.configuration_dp import DPConfig
from policies.nn.chunk_model import ChunkDiffusionModel
from policies.nn.normalize import Normalizer


class DiffusionPolicy(ChunkDiffusionModel):
    policy_type = "dp"

    def __init__(self, cfg: DPConfig) -> None:
        super().__init__(cfg.obs, cfg.diffusion, cfg.horizon, ACTION_DIM, cfg.horizon,
                         cfg.action_offset, clip_sample=cfg.clip_sample,
                         action_frame=cfg.action_frame)
        self.cfg = cfg
        self.action_norm = Normalizer(ACTION_DIM)

    @torch.no_grad()
    def fit_target_stats(self, chunks: torch.Tensor) -> None:
        self.action_norm.fit(chunks)

    def encode_target(self, actions: torch.Tensor) -> torch.Tensor:
        return self.action_norm.normalize(actions)

    def decode_target(self, x: torch.Tensor) -> torch.Tensor:
        return self.action_norm.unnormalize(x)
