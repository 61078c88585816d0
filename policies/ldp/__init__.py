"""Latent Diffusion Policy: diffusion over the action autoencoder's 8x8 latents."""

from typing import Any

from policies.training.checkpoint import from_dict
from policies.training.model_types import register_model_type


def _build(config: dict[str, Any]):
    from policies.ldp.configuration_ldp import LDPConfig
    from policies.ldp.modeling_ldp import LatentDiffusionPolicy
    from policies.vae.configuration_vae import VAEConfig

    return LatentDiffusionPolicy(from_dict(LDPConfig, config["policy"]),
                                 from_dict(VAEConfig, config["vae"]))


register_model_type("ldp", _build)
