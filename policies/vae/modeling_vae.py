"""The action autoencoder: a 1D CNN encoder to a diagonal Gaussian over (T', D_z) latents,
and an MLP decoder back to the (T, 10) chunk. Works on normalized actions; the action
normalizer (fitted on the training demos) is part of the model and its checkpoint."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from policies.data.action_repr import GRIP, POS, ROT, rotation_angle_deg
from policies.nn.normalize import Normalizer
from policies.vae.configuration_vae import VAEConfig


def _gn(c: int) -> nn.GroupNorm:
    return nn.GroupNorm(8 if c % 8 == 0 else 1, c)


class ActionVAE(nn.Module):
    def __init__(self, cfg: VAEConfig) -> None:
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        chans = cfg.encoder_channels
        layers: list[nn.Module] = [nn.Conv1d(cfg.action_dim, chans[0], 5, 1, 2), _gn(chans[0]),
                                   nn.Mish()]
        for cin, cout in zip(chans[:-1], chans[1:]):
            # Each stage halves the time axis: 32 -> 16 -> 8 with three channel stages.
            layers += [nn.Conv1d(cin, cout, 4, 2, 1), _gn(cout), nn.Mish(),
                       nn.Conv1d(cout, cout, 3, 1, 1), _gn(cout), nn.Mish()]
        self.encoder = nn.Sequential(*layers)
        self.to_moments = nn.Conv1d(chans[-1], 2 * cfg.latent_dim, 1)
        # Start with narrow posteriors (std ~0.05): unit-variance sampling noise at
        # initialization drowns the small initial means and stalls the reconstruction.
        with torch.no_grad():
            self.to_moments.bias[cfg.latent_dim:].fill_(-6.0)
        dims = [cfg.latent_len * cfg.latent_dim, *cfg.decoder_hidden]
        mlp: list[nn.Module] = []
        for din, dout in zip(dims[:-1], dims[1:]):
            mlp += [nn.Linear(din, dout), nn.Mish()]
        mlp.append(nn.Linear(dims[-1], cfg.horizon * cfg.action_dim))
        self.decoder = nn.Sequential(*mlp)
        self.action_norm = Normalizer(cfg.action_dim)

    def encode(self, actions_norm: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalized (B, T, 10) -> posterior mean and log-variance, each (B, T', D_z)."""
        h = self.to_moments(self.encoder(actions_norm.transpose(1, 2)))
        mean, logvar = h.transpose(1, 2).chunk(2, dim=-1)
        return mean, logvar.clamp(-20.0, 10.0)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """(B, T', D_z) -> normalized (B, T, 10)."""
        out = self.decoder(z.flatten(1))
        return out.view(-1, self.cfg.horizon, self.cfg.action_dim)

    def encode_actions(self, actions: torch.Tensor) -> torch.Tensor:
        """Physical actions -> posterior mean (the LDP's diffusion target)."""
        return self.encode(self.action_norm.normalize(actions))[0]

    def decode_actions(self, z: torch.Tensor) -> torch.Tensor:
        """Latent -> physical actions (10-D, rotation not yet re-orthonormalized)."""
        return self.action_norm.unnormalize(self.decode(z))

    def compute_loss(self, actions: torch.Tensor,
                     generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        target = self.action_norm.normalize(actions)
        mean, logvar = self.encode(target)
        noise = torch.randn(mean.shape, generator=generator, device=mean.device)
        z = mean + torch.exp(0.5 * logvar) * noise  # reparameterization
        recon = self.decode(z)
        l1 = F.l1_loss(recon, target)
        l2 = F.mse_loss(recon, target)
        # KL to N(0, I), averaged over latent elements like the reconstruction terms.
        kl = 0.5 * (mean.pow(2) + logvar.exp() - 1.0 - logvar).mean()
        loss = self.cfg.l1_weight * l1 + self.cfg.l2_weight * l2 + self.cfg.kl_weight * kl
        return {"loss": loss, "l1": l1, "l2": l2, "kl": kl}


@torch.no_grad()
def reconstruction_errors(vae: ActionVAE, chunks: torch.Tensor,
                          batch_size: int = 1024) -> dict[str, float]:
    """Errors of mean-latent reconstructions in physical units: mean and max TCP position
    error (mm), mean and max rotation error (deg), mean gripper width error (mm)."""
    was_training = vae.training
    vae.eval()
    pos, rot, grip = [], [], []
    for i in range(0, len(chunks), batch_size):
        a = chunks[i:i + batch_size]
        r = vae.decode_actions(vae.encode_actions(a))
        pos.append(torch.linalg.norm(r[..., POS] - a[..., POS], dim=-1).flatten())
        rot.append(rotation_angle_deg(r[..., ROT], a[..., ROT]).flatten())
        grip.append((r[..., GRIP] - a[..., GRIP]).abs().flatten())
    vae.train(was_training)
    pos_t, rot_t, grip_t = torch.cat(pos), torch.cat(rot), torch.cat(grip)
    return {"pos_mean_mm": 1000 * pos_t.mean().item(), "pos_max_mm": 1000 * pos_t.max().item(),
            "rot_mean_deg": rot_t.mean().item(), "rot_max_deg": rot_t.max().item(),
            "gripper_mean_mm": 1000 * grip_t.mean().item()}
