"""Configuration of the Latent Diffusion Policy; ``LDP_PRESETS`` holds the named ones."""

from __future__ import annotations

from dataclasses import dataclass, field

from policies.nn.chunk_model import DiffusionConfig, small_diffusion
from policies.nn.obs_encoder import ObsConfig, cpu_obs, proprio_obs
from policies.runtime.executor import ExecutionConfig
from policies.training.training import PolicyTrainConfig, cpu_train, proprio_train


@dataclass
class LDPConfig:
    obs: ObsConfig = field(default_factory=ObsConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    execution: ExecutionConfig = field(default_factory=ExecutionConfig)
    train: PolicyTrainConfig = field(default_factory=PolicyTrainConfig)
    # The VAE (its config, weights and action normalizer) comes from its checkpoint; the
    # chunk horizon and action offset are the VAE's.


LDP_PRESETS: dict[str, LDPConfig] = {
    # The paper: 4 RGB-D frames of both cameras at 128x128, ResNet-18, 20-step proprio history,
    # 100 DDPM steps, AdamW lr 1e-4 wd 1e-6, batch 64, 400 epochs, EMA, cosine schedule.
    "paper": LDPConfig(),
    # Two CPU cores, under an hour: 64x64 images, a quarter-width ResNet-18,
    # a small U-Net and 10 DDIM steps (4 frames and a 20-step history, as the paper).
    "cpu": LDPConfig(obs=cpu_obs(), diffusion=small_diffusion(), train=cpu_train()),
    # No cameras: the proprioceptive history and the goal pose alone (the keyframe goal
    # carries where the cup is and where it goes), plus the goal relative to the hand.
    # Trains in minutes on a CPU core, and a run needs no rendering (obs_mode state_dict).
    "proprio": LDPConfig(obs=proprio_obs(), diffusion=small_diffusion(), train=proprio_train()),
}
