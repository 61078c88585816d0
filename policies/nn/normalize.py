"""Per-dimension min-max normalization to [-1, 1], with statistics that travel in checkpoints."""

from __future__ import annotations

import torch
from torch import nn


class Normalizer(nn.Module):
    """``x -> 2 (x - min) / (max - min) - 1`` per feature (the last axis).

    Features whose range is (nearly) constant in the data are only centred: dividing by a tiny
    range would blow noise up. The statistics are buffers, so they are saved with the model.
    """

    def __init__(self, dim: int, min_range: float = 1e-4) -> None:
        super().__init__()
        self.min_range = min_range
        self.register_buffer("low", torch.zeros(dim))
        self.register_buffer("high", torch.ones(dim))
        self.register_buffer("fitted", torch.zeros((), dtype=torch.bool))

    @torch.no_grad()
    def fit(self, data: torch.Tensor) -> Normalizer:
        flat = data.reshape(-1, data.shape[-1]).float()
        if flat.shape[-1] != self.low.numel():
            raise ValueError(f"normalizer for {self.low.numel()} features got {flat.shape[-1]}")
        low, high = flat.min(0).values, flat.max(0).values
        centre = 0.5 * (low + high)
        small = (high - low) < self.min_range
        low = torch.where(small, centre - 1.0, low)
        high = torch.where(small, centre + 1.0, high)
        self.low.copy_(low)
        self.high.copy_(high)
        self.fitted.fill_(True)
        return self

    def _check(self) -> None:
        if not bool(self.fitted):
            raise RuntimeError("normalizer used before fit() or loading a checkpoint")

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        self._check()
        return 2.0 * (x - self.low) / (self.high - self.low) - 1.0

    def unnormalize(self, x: torch.Tensor) -> torch.Tensor:
        self._check()
        return (x + 1.0) * 0.5 * (self.high - self.low) + self.low
