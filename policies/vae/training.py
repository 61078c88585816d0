"""Training of the action autoencoder (scripts/train_vae.py) on the shared loop
(``policies.training.training.fit``)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch
from torch import nn
from torch.utils.data import TensorDataset

from policies.data.action_repr import rigid_augment
from policies.data.dataset import action_chunks, load_episodes, split_episodes
from policies.training.checkpoint import config_dict
from policies.training.distributed import is_main_process
from policies.training.training import FitSettings, RunConfig, fit, seed_everything
from policies.vae.modeling_vae import ActionVAE, reconstruction_errors


def train_vae(cfg, data: list[Path], run: RunConfig) -> dict:
    """Fit the action autoencoder; report mean-latent reconstruction errors (mm, deg) on the
    held-out demos (or the training demos when there are none)."""
    tc = cfg.train
    seed_everything(tc.seed)
    episodes = load_episodes(data, action_offset=cfg.action_offset)
    train_eps, val_eps = split_episodes(episodes, tc.val_fraction, tc.seed)
    chunks = action_chunks(train_eps, cfg.horizon, cfg.action_frame)
    model = ActionVAE(cfg)
    resume_from = run.resume_checkpoint()
    yaw = math.radians(tc.augment_yaw_deg)
    augmenting = tc.augment_shift > 0 or yaw > 0

    def augment(actions: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        if not augmenting:
            return actions
        return rigid_augment(actions, tc.augment_shift, yaw, generator)

    if resume_from is None:
        # With augmentation the normalizer spans the moved chunks too.
        moved = augment(chunks, torch.Generator().manual_seed(tc.seed + 1))
        model.action_norm.fit(torch.cat([chunks, moved]) if augmenting else chunks)

    def loss(vae: nn.Module, batch: list[torch.Tensor], generator: torch.Generator
             ) -> dict[str, torch.Tensor]:
        return vae.compute_loss(augment(batch[0], generator), generator=generator)

    settings = FitSettings("vae", config_dict(vae=cfg), tc.epochs, tc.batch_size, tc.lr,
                           tc.weight_decay, tc.seed, loss_fn=loss, resume_from=resume_from)
    result = fit(model, TensorDataset(chunks), None, settings, run)
    held_out = action_chunks(val_eps, cfg.horizon, cfg.action_frame) if val_eps else chunks
    result["reconstruction"] = reconstruction_errors(model, held_out)
    result["reconstruction_on"] = "held-out demos" if val_eps else "training demos"
    if is_main_process():
        (Path(run.out) / "reconstruction.json").write_text(json.dumps(
            {k: result[k] for k in ("reconstruction", "reconstruction_on")}, indent=2))
    return result
