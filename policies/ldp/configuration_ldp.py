"""Configuration of the Latent Diffusion Policy; ``LDP_PRESETS`` holds the named ones (shared
with the DP, ``policies.training.presets``)."""

from __future__ import annotations

from dataclasses import dataclass, field

from policies.nn.chunk_model import DiffusionConfig
from policies.nn.obs_encoder import ObsConfig
from policies.runtime.executor import ExecutionConfig
from policies.training.presets import chunk_policy_presets
from policies.training.training import PolicyTrainConfig


@dataclass
class LDPConfig:
    obs: ObsConfig = field(default_factory=ObsConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    execution: ExecutionConfig = field(default_factory=ExecutionConfig)
    train: PolicyTrainConfig = field(default_factory=PolicyTrainConfig)
    # The VAE (its config, weights and action normalizer) comes from its checkpoint; the
    # chunk horizon and action offset are the VAE's.


LDP_PRESETS: dict[str, LDPConfig] = chunk_policy_presets(LDPConfig)
