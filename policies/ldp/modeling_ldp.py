"""The Latent Diffusion Policy: DDPM over the frozen VAE's posterior means, scaled to unit
variance; the VAE decoder turns a denoised latent into the 32-step action chunk."""

from __future__ import annotations

import torch

from policies.ldp.configuration_ldp import LDPConfig
from policies.nn.chunk_model import ChunkDiffusionModel
from policies.vae.configuration_vae import VAEConfig
from policies.vae.modeling_vae import ActionVAE


class LatentDiffusionPolicy(ChunkDiffusionModel):
    policy_type = "ldp"

    def __init__(self, cfg: LDPConfig, vae_cfg: VAEConfig) -> None:
        super().__init__(cfg.obs, cfg.diffusion, vae_cfg.latent_len, vae_cfg.latent_dim,
                         vae_cfg.horizon, vae_cfg.action_offset, clip_sample=None,
                         action_frame=vae_cfg.action_frame)
        self.cfg, self.vae_cfg = cfg, vae_cfg
        self.vae = ActionVAE(vae_cfg).eval().requires_grad_(False)
        # 1 / std of the latent means over the training chunks (a scalar, as Stable Diffusion's
        # scale factor): the diffusion prior is N(0, I), so the targets should be unit scale.
        self.register_buffer("latent_scale", torch.ones(()))

    def train(self, mode: bool = True) -> LatentDiffusionPolicy:
        super().train(mode)
        self.vae.eval()  # frozen
        return self

    def load_vae(self, state_dict: dict) -> None:
        self.vae.load_state_dict(state_dict)

    @torch.no_grad()
    def fit_target_stats(self, chunks: torch.Tensor) -> None:
        means = torch.cat([self.vae.encode_actions(c) for c in chunks.split(1024)])
        self.latent_scale.fill_(1.0 / means.std().clamp(min=1e-6).item())

    def encode_target(self, actions: torch.Tensor) -> torch.Tensor:
        return self.vae.encode_actions(actions) * self.latent_scale

    def decode_target(self, x: torch.Tensor) -> torch.Tensor:
        return self.vae.decode_actions(x / self.latent_scale)
