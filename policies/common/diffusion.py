"""DDPM training and DDIM sampling (epsilon prediction), plus an EMA of model weights.

Written out instead of taken from ``diffusers`` (not installed here). The noise schedule is
the squared-cosine one Diffusion Policy uses (``squaredcos_cap_v2``). Samples are not clipped:
the LDP's latent targets are unbounded (scaled to unit variance, not to [-1, 1]).
"""

from __future__ import annotations

import copy
import math

import torch
from torch import nn


def cosine_betas(num_steps: int, max_beta: float = 0.999) -> torch.Tensor:
    def alpha_bar(t: float) -> float:
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

    betas = [min(1 - alpha_bar((i + 1) / num_steps) / alpha_bar(i / num_steps), max_beta)
             for i in range(num_steps)]
    return torch.tensor(betas, dtype=torch.float64)


class NoiseScheduler:
    def __init__(self, num_train_steps: int = 100, clip_sample: float | None = None) -> None:
        if num_train_steps < 1:
            raise ValueError(f"num_train_steps must be >= 1, got {num_train_steps}")
        self.num_train_steps = num_train_steps
        self.clip_sample = clip_sample
        betas = cosine_betas(num_train_steps)
        self.alphas_cumprod = torch.cumprod(1.0 - betas, 0).float()

    def add_noise(self, x0: torch.Tensor, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        abar = self.alphas_cumprod.to(x0.device)[t].view(-1, *([1] * (x0.ndim - 1)))
        return abar.sqrt() * x0 + (1 - abar).sqrt() * noise

    def ddim_timesteps(self, num_inference_steps: int) -> list[int]:
        if not 1 <= num_inference_steps <= self.num_train_steps:
            raise ValueError(f"num_inference_steps must be in 1..{self.num_train_steps}, got "
                             f"{num_inference_steps}")
        ratio = self.num_train_steps // num_inference_steps
        return [i * ratio for i in reversed(range(num_inference_steps))]

    @torch.no_grad()
    def ddim_sample(self, model, shape: tuple[int, ...], cond: torch.Tensor,
                    num_inference_steps: int, generator: torch.Generator | None = None,
                    device: torch.device | str = "cpu") -> torch.Tensor:
        """Deterministic DDIM (eta = 0) from pure noise; ``model(x, t, cond)`` predicts eps."""
        x = torch.randn(shape, generator=generator, device=device)
        abar = self.alphas_cumprod.to(device)
        steps = self.ddim_timesteps(num_inference_steps)
        for i, t in enumerate(steps):
            t_batch = torch.full((shape[0],), t, device=device, dtype=torch.long)
            eps = model(x, t_batch, cond)
            a_t = abar[t]
            a_prev = abar[steps[i + 1]] if i + 1 < len(steps) else torch.tensor(1.0, device=device)
            x0 = (x - (1 - a_t).sqrt() * eps) / a_t.sqrt()
            if self.clip_sample is not None:
                x0 = x0.clamp(-self.clip_sample, self.clip_sample)
                eps = (x - a_t.sqrt() * x0) / (1 - a_t).sqrt()
            x = a_prev.sqrt() * x0 + (1 - a_prev).sqrt() * eps
        return x


class EMA:
    """Exponential moving average of a model's parameters with Diffusion Policy's warmup
    (decay = 1 - (1 + step / inv_gamma) ** -power, capped at max_decay)."""

    def __init__(self, model: nn.Module, power: float = 0.75, inv_gamma: float = 1.0,
                 max_decay: float = 0.9999) -> None:
        self.model = copy.deepcopy(model).eval().requires_grad_(False)
        self.power, self.inv_gamma, self.max_decay = power, inv_gamma, max_decay
        self.step = 0

    def decay(self) -> float:
        value = 1 - (1 + self.step / self.inv_gamma) ** -self.power
        return max(0.0, min(value, self.max_decay))

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        decay = self.decay()
        for ema_p, p in zip(self.model.parameters(), model.parameters()):
            ema_p.mul_(decay).add_(p.detach(), alpha=1 - decay)
        for ema_b, b in zip(self.model.buffers(), model.buffers()):
            ema_b.copy_(b)
        self.step += 1

    def state_dict(self) -> dict:
        return {"model": self.model.state_dict(), "step": self.step}

    def load_state_dict(self, state: dict) -> None:
        self.model.load_state_dict(state["model"])
        self.step = int(state["step"])
