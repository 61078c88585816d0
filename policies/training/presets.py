"""The named configurations of the chunk diffusion policies (LDP and DP): each name gives
both the same observations, denoiser and training, whatever the policy diffuses."""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

from policies.nn.chunk_model import small_diffusion
from policies.nn.obs_encoder import cpu_obs, proprio_obs
from policies.training.training import cpu_train, proprio_train

Config = TypeVar("Config")


def chunk_policy_presets(make: Callable[..., Config]) -> dict[str, Config]:
    """``make`` (a policy's config class, taking ``obs``, ``diffusion`` and ``train``) built
    for each named configuration; its other fields keep their defaults."""
    return {
        # The paper: 4 RGB-D frames of both cameras at 128x128, ResNet-18, 20-step proprio
        # history, 100 DDPM steps, AdamW lr 1e-4 wd 1e-6, batch 64, 400 epochs, EMA, cosine
        # schedule.
        "paper": make(),
        # Two CPU cores, under an hour: 64x64 images, a quarter-width ResNet-18,
        # a small U-Net and 10 DDIM steps (4 frames and a 20-step history, as the paper).
        "cpu": make(obs=cpu_obs(), diffusion=small_diffusion(), train=cpu_train()),
        # No cameras: the proprioceptive history and the goal pose alone (the keyframe goal
        # carries where the cup is and where it goes), plus the goal relative to the hand.
        # Trains in minutes on a CPU core, and a run needs no rendering (obs_mode state_dict).
        "proprio": make(obs=proprio_obs(), diffusion=small_diffusion(), train=proprio_train()),
    }
