"""Train the action autoencoder on FMB demos (.h5 + .json with fmb keyframes).

    python scripts/train_vae.py cpu --data demos/train --run.out runs/vae
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from fmb_tasks import cli
from policies.training.cli import preset_cli, require_data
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
    require_data(args.data)
    cfg = args.vae
    result = train_vae(cfg, args.data, args.run)
    print_summary(result, reconstruction_on=result["reconstruction_on"],
                  **result["reconstruction"])


if __name__ == "__main__":
    cli.run(main, preset_cli(VAE_PRESETS, lambda cfg: Args(vae=cfg)))
