"""Train the action autoencoder on FMB demos (.h5 + .json with fmb keyframes).

    python scripts/train_vae.py cpu --data demos/train --run.out runs/vae
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import tyro

from fmb_tasks import cli
from policies.training.training import RunConfig, print_summary
from policies.vae.configuration_vae import VAE_PRESETS, VAEConfig
from policies.vae.training import train_vae


@dataclass
class Args:
    data: list[Path] = field(default_factory=list)
    """Demo .h5 files or folders of them."""
    vae: VAEConfig = field(default_factory=lambda: VAE_PRESETS["cpu"])
    """The model and training configuration (starts from the chosen preset)."""
    run: RunConfig = field(default_factory=RunConfig)


def main(args: Args) -> None:
    if not args.data:
        raise ValueError("--data needs one or more demo .h5 files or folders")
    cfg = args.vae
    result = train_vae(cfg, args.data, args.run)
    print_summary(result, reconstruction_on=result["reconstruction_on"],
                  **result["reconstruction"])


if __name__ == "__main__":
    # The first argument names the preset; options override its fields.
    cli.run(main, lambda: tyro.extras.overridable_config_cli(
        {name: (f"the {name} configuration", Args(vae=cfg)) for name, cfg in VAE_PRESETS.items()}))
