"""Action autoencoder (VAE) that compresses 32x10 action chunks to 8x8 latents."""

from typing import Any

from policies.training.checkpoint import from_dict
from policies.training.model_types import register_model_type


def _build(config: dict[str, Any]):
    from policies.vae.configuration_vae import VAEConfig
    from policies.vae.modeling_vae import ActionVAE

    return ActionVAE(from_dict(VAEConfig, config["vae"]))


register_model_type("vae", _build)
