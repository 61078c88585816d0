"""Tiny model configurations for fast tests (same code paths as the paper/cpu presets)."""

from __future__ import annotations

from policies.dp.configuration_dp import DPConfig
from policies.ldp.configuration_ldp import LDPConfig
from policies.nn.chunk_model import DiffusionConfig
from policies.nn.obs_encoder import ObsConfig
from policies.training.training import PolicyTrainConfig
from policies.vae.configuration_vae import VAEConfig, VAETrainConfig

CAMERA_SIZE = 32  # demo camera images (px): small keeps the recording fast
OBS = ObsConfig(input_size=32, n_obs_steps=2, proprio_history=4, vision_width=8,
                vision_feature_dim=16, num_keypoints=4)
DIFFUSION = DiffusionConfig(num_train_steps=20, num_inference_steps=4, down_dims=(16, 32),
                            step_embed_dim=16)
TRAIN = PolicyTrainConfig(epochs=1, batch_size=16, lr=1e-3, warmup_steps=0)


def vae_config(**kw) -> VAEConfig:
    return VAEConfig(encoder_channels=(16, 16, 16), decoder_hidden=(128,),
                     train=VAETrainConfig(epochs=100, batch_size=32, val_fraction=0.0), **kw)


def ldp_config() -> LDPConfig:
    return LDPConfig(obs=OBS, diffusion=DIFFUSION, train=TRAIN)


def dp_config() -> DPConfig:
    return DPConfig(obs=OBS, diffusion=DIFFUSION, train=TRAIN)
