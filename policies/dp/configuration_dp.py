"""Configuration of the raw-action Diffusion Policy baseline; ``DP_PRESETS`` holds the named
ones, matching the LDP presets except for what is diffused."""

from __future__ import annotations

from dataclasses import dataclass, field

from policies.nn.chunk_model import DiffusionConfig, small_diffusion
from policies.nn.obs_encoder import ObsConfig, cpu_obs, proprio_obs
from policies.runtime.executor import ExecutionConfig
from policies.training.training import PolicyTrainConfig, cpu_train, proprio_train


@dataclass
class DPConfig:
    horizon: int = 32
    action_offset: int = 3  # as the VAE's: action t = TCP pose of step t + offset
    action_frame: str = "world"  # or "goal", as the VAE's
    clip_sample: float | None = 1.0  # normalized actions live in [-1, 1]
    obs: ObsConfig = field(default_factory=ObsConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    execution: ExecutionConfig = field(default_factory=ExecutionConfig)
    train: PolicyTrainConfig = field(default_factory=PolicyTrainConfig)


DP_PRESETS: dict[str, DPConfig] = {
    "paper": DPConfig(),
    "cpu": DPConfig(obs=cpu_obs(), diffusion=small_diffusion(), train=cpu_train()),
    # No cameras: the proprioceptive history and the goal pose alone (the keyframe goal
    # carries where the cup is and where it goes), plus the goal relative to the hand.
    # Trains in minutes on a CPU core, and a run needs no rendering (obs_mode state_dict).
    "proprio": DPConfig(obs=proprio_obs(), diffusion=small_diffusion(), train=proprio_train()),
}
