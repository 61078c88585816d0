"""Diffusion Policy's conditional 1D temporal U-Net: residual conv blocks whose features are
modulated by FiLM (per-channel scale and bias) from the diffusion step and the condition."""

from __future__ import annotations

import math

import torch
from torch import nn


class SinusoidalPosEmb(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freq = torch.exp(torch.arange(half, device=t.device) * (-math.log(10000) / (half - 1)))
        arg = t.float()[:, None] * freq[None]
        return torch.cat([arg.sin(), arg.cos()], dim=-1)


def _groups(channels: int, n_groups: int) -> int:
    # GroupNorm needs the channel count divisible by the group count (tiny test configs).
    while channels % n_groups:
        n_groups -= 1
    return n_groups


class Conv1dBlock(nn.Sequential):
    def __init__(self, cin: int, cout: int, kernel: int, n_groups: int = 8) -> None:
        super().__init__(nn.Conv1d(cin, cout, kernel, padding=kernel // 2),
                         nn.GroupNorm(_groups(cout, n_groups), cout), nn.Mish())


class CondResBlock1D(nn.Module):
    def __init__(self, cin: int, cout: int, cond_dim: int, kernel: int, n_groups: int) -> None:
        super().__init__()
        self.blocks = nn.ModuleList([Conv1dBlock(cin, cout, kernel, n_groups),
                                     Conv1dBlock(cout, cout, kernel, n_groups)])
        self.cout = cout
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * cout))
        self.residual = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        out = self.blocks[0](x)
        scale, bias = self.film(cond).view(-1, 2, self.cout, 1).unbind(1)
        out = scale * out + bias
        out = self.blocks[1](out)
        return out + self.residual(x)


class ConditionalUnet1D(nn.Module):
    """eps(x, t, cond) for x of shape (B, T, C); T must be divisible by 2^(levels - 1)."""

    def __init__(self, input_dim: int, cond_dim: int, down_dims: tuple[int, ...] = (256, 512, 1024),
                 step_embed_dim: int = 256, kernel_size: int = 5, n_groups: int = 8) -> None:
        super().__init__()
        self.levels = len(down_dims)
        self.step_encoder = nn.Sequential(
            SinusoidalPosEmb(step_embed_dim), nn.Linear(step_embed_dim, 4 * step_embed_dim),
            nn.Mish(), nn.Linear(4 * step_embed_dim, step_embed_dim))
        cdim = step_embed_dim + cond_dim
        dims = [input_dim, *down_dims]
        pairs = list(zip(dims[:-1], dims[1:]))
        self.down = nn.ModuleList()
        for i, (cin, cout) in enumerate(pairs):
            last = i == len(pairs) - 1
            self.down.append(nn.ModuleList([
                CondResBlock1D(cin, cout, cdim, kernel_size, n_groups),
                CondResBlock1D(cout, cout, cdim, kernel_size, n_groups),
                nn.Conv1d(cout, cout, 3, 2, 1) if not last else nn.Identity()]))
        mid = down_dims[-1]
        self.mid = nn.ModuleList([CondResBlock1D(mid, mid, cdim, kernel_size, n_groups),
                                  CondResBlock1D(mid, mid, cdim, kernel_size, n_groups)])
        self.up = nn.ModuleList()
        # As in Diffusion Policy: every up level upsamples (the deepest down level did not
        # downsample), and the skip of the first level is not used.
        for cin, cout in reversed(pairs[1:]):
            self.up.append(nn.ModuleList([
                CondResBlock1D(cout * 2, cin, cdim, kernel_size, n_groups),
                CondResBlock1D(cin, cin, cdim, kernel_size, n_groups),
                nn.ConvTranspose1d(cin, cin, 4, 2, 1)]))
        self.final = nn.Sequential(Conv1dBlock(down_dims[0], down_dims[0], kernel_size, n_groups),
                                   nn.Conv1d(down_dims[0], input_dim, 1))

    def forward(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        if x.shape[1] % (2 ** (self.levels - 1)):
            raise ValueError(f"sequence length {x.shape[1]} must be divisible by "
                             f"{2 ** (self.levels - 1)} for {self.levels} U-Net levels")
        feature = torch.cat([self.step_encoder(t), cond], dim=-1)
        h = x.transpose(1, 2)
        skips = []
        for res1, res2, down in self.down:
            h = res2(res1(h, feature), feature)
            skips.append(h)
            h = down(h)
        for block in self.mid:
            h = block(h, feature)
        for res1, res2, up in self.up:
            h = torch.cat([h, skips.pop()], dim=1)
            h = up(res2(res1(h, feature), feature))
        return self.final(h).transpose(1, 2)
