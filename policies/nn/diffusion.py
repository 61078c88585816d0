"""DDPM training and DDIM sampling (epsilon prediction), plus an EMA of model weights.

Both are thin wrappers over ``diffusers``, the field's standard implementation (LeRobot's and
ManiSkill's Diffusion Policy baselines take their schedulers from it, ManiSkill's also
``EMAModel``), so the equations are the ones everybody else runs; this module only keeps the
interface the policies and checkpoints use.

- Schedule: ``DDPMScheduler`` (training, ``add_noise``) and ``DDIMScheduler`` (sampling), both
  ``beta_schedule="squaredcos_cap_v2"`` (Diffusion Policy's squared-cosine schedule) and
  ``prediction_type="epsilon"``. DDIM runs deterministically (``eta=0``) with "leading" spacing
  and ``steps_offset=0`` (timesteps ``[i * (T // n) for i in reversed(range(n))]``) and
  ``set_alpha_to_one=True`` (the last step lands on alpha_bar = 1).
- Clipping: ``clip_sample=None`` (the default) does not clip: the LDP's latent targets are
  unbounded (scaled to unit variance, not to [-1, 1]). A number clips the predicted x0 to
  [-clip, clip] and re-derives eps from it (``use_clipped_model_output=True``).
- ``alphas_cumprod`` is not diffusers' own: it is the cumulative product of the same
  squared-cosine betas (diffusers' equal ours rounded to float32) taken in float64, then
  float32. diffusers multiplies float32 betas in float32: every
  alpha_bar is within 3e-7 (1.2e-7 at T = 100), but the capped last beta (0.999 in float32)
  moves the last alpha_bar (2.4e-7 at T = 100) by 1.3e-5 relative, and the first step of a
  100-step unclipped DDIM divides by its square root: samples then differ by up to 1.2e-4
  (measured with an exact Gaussian denoiser; 10 steps or clipping: up to 1.0e-6). With this
  table both schedulers give the reference equations' samples exactly, so trained checkpoints
  sample the same with either implementation (tests/policies/test_diffusion.py).
- EMA: ``diffusers.training_utils.EMAModel`` with ``use_ema_warmup=True`` is Diffusion Policy's
  warm-up decay ``1 - (1 + step / inv_gamma) ** -power``, capped at ``decay`` (max 0.9999),
  ``min_decay=0``. Its step count matches ours with ``update_after_step=0``: the k-th update
  (k = 1, 2, ...) uses step k - 1, so the first update copies the weights (decay 0). Its shadow
  parameters are the averaged model's own parameters, so ``state_dict()["model"]`` stays a plain
  model state dict; buffers are copied (EMAModel tracks parameters only). Decays are the same
  floats. Weights agree to float32 rounding: EMAModel updates ``e -= (1 - d) * (e - p)`` where
  the old code did ``e * d + p * (1 - d)``, and copies frozen (``requires_grad=False``)
  parameters instead of averaging a constant. Over 300 steps the two stay within 6e-7 (1.3e-6
  with a decay capped at 0.97), EMAModel being the closer to the update done in float64.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable

import torch
from diffusers import DDIMScheduler, DDPMScheduler
from torch import nn

EpsFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]


def cosine_betas(num_steps: int, max_beta: float = 0.999) -> torch.Tensor:
    """diffusers' ``squaredcos_cap_v2`` betas, kept in float64 (see the module docstring)."""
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
        common = dict(num_train_timesteps=num_train_steps, beta_schedule="squaredcos_cap_v2",
                      prediction_type="epsilon", clip_sample=clip_sample is not None,
                      clip_sample_range=1.0 if clip_sample is None else float(clip_sample))
        self.ddpm = DDPMScheduler(**common)
        self.ddim = DDIMScheduler(**common, set_alpha_to_one=True, steps_offset=0,
                                  timestep_spacing="leading")
        # float64 betas and product (see the module docstring); add_noise and the DDIM step read
        # only this table (and final_alpha_cumprod = 1).
        alphas_cumprod = torch.cumprod(1.0 - cosine_betas(num_train_steps), 0).float()
        self.ddpm.alphas_cumprod = alphas_cumprod
        self.ddim.alphas_cumprod = alphas_cumprod.clone()

    @property
    def alphas_cumprod(self) -> torch.Tensor:
        return self.ddim.alphas_cumprod

    def add_noise(self, x0: torch.Tensor, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return self.ddpm.add_noise(x0, noise, t)

    def ddim_timesteps(self, num_inference_steps: int) -> list[int]:
        if not 1 <= num_inference_steps <= self.num_train_steps:
            raise ValueError(f"num_inference_steps must be in 1..{self.num_train_steps}, got "
                             f"{num_inference_steps}")
        self.ddim.set_timesteps(num_inference_steps)
        return [int(t) for t in self.ddim.timesteps]

    @torch.no_grad()
    def ddim_sample(self, model: EpsFn, shape: tuple[int, ...], cond: torch.Tensor,
                    num_inference_steps: int, generator: torch.Generator | None = None,
                    device: torch.device | str = "cpu") -> torch.Tensor:
        """Deterministic DDIM (eta = 0) from pure noise; ``model(x, t, cond)`` predicts eps."""
        steps = self.ddim_timesteps(num_inference_steps)  # also sets the DDIM scheduler's steps
        x = torch.randn(shape, generator=generator, device=device)
        for t in steps:
            t_batch = torch.full((shape[0],), t, device=device, dtype=torch.long)
            eps = model(x, t_batch, cond)
            x = self.ddim.step(eps, t, x, eta=0.0,
                               use_clipped_model_output=self.clip_sample is not None,
                               return_dict=False)[0]
        return x


class EMA:
    """Exponential moving average of a model's parameters with Diffusion Policy's warmup
    (decay = 1 - (1 + step / inv_gamma) ** -power, capped at max_decay), on diffusers'
    ``EMAModel``. ``model`` is the averaged copy; ``state_dict()["model"]`` its state dict."""

    def __init__(self, model: nn.Module, power: float = 0.75, inv_gamma: float = 1.0,
                 max_decay: float = 0.9999) -> None:
        # Imported here: diffusers.training_utils pulls in diffusers' model zoo (seconds of
        # import time), which only training needs.
        from diffusers.training_utils import EMAModel

        self.model = copy.deepcopy(model).eval().requires_grad_(False)
        self.power, self.inv_gamma, self.max_decay = power, inv_gamma, max_decay
        self._ema = EMAModel([], decay=max_decay, min_decay=0.0, update_after_step=0,
                             use_ema_warmup=True, inv_gamma=inv_gamma, power=power, foreach=True)
        # The averaged model's parameters are the shadow parameters (updated in place): no
        # second copy of the weights, and self.model is always current.
        self._ema.shadow_params = list(self.model.parameters())

    @property
    def step(self) -> int:
        """Updates done so far."""
        return self._ema.optimization_step

    def decay(self) -> float:
        """The decay the next ``update`` applies."""
        return self._ema.get_decay(self._ema.optimization_step + 1)

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        self._ema.step(model.parameters())
        for ema_b, b in zip(self.model.buffers(), model.buffers()):
            ema_b.copy_(b)

    def state_dict(self) -> dict:
        return {"model": self.model.state_dict(), "step": self.step}

    def load_state_dict(self, state: dict) -> None:
        self.model.load_state_dict(state["model"])  # in place: the shadow parameters follow
        self._ema.optimization_step = int(state["step"])
