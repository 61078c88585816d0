"""Configuration of the raw-action Diffusion Policy baseline; ``DP_PRESETS`` holds the named
ones, the LDP's presets (``policies.training.presets``) except for what is diffused."""

from __future__ import annotations

from dataclasses import dataclass, field

from policies.nn.chunk_model import DiffusionConfig
from policies.nn.obs_encoder import ObsConfig
from policies.runtime.executor import ExecutionConfig
from policies.training.presets import chunk_policy_presets
from policies.training.training import PolicyTrainConfig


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


DP_PRESETS: dict[str, DPConfig] = chunk_policy_presets(DPConfig)
