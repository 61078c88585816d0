"""Train the Latent Diffusion Policy on FMB rgbd demos, on top of a trained VAE.

    python scripts/train_ldp.py cpu --data demos/train --vae runs/vae/last.pt \
        --ldp.obs.proprio-history 20 --run.out runs/ldp
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from fmb_tasks import cli
from policies.ldp.configuration_ldp import LDP_PRESETS, LDPConfig
from policies.ldp.modeling_ldp import LatentDiffusionPolicy
from policies.periodic_eval import periodic_evaluation
from policies.training.checkpoint import build_model, config_dict, read_checkpoint
from policies.training.cli import preset_cli, require_data
from policies.training.training import RunConfig, print_summary, train_policy


@dataclass
class Args:
    data: list[Path] = field(default_factory=list)
    """Demo .h5 files or folders of them, recorded or replayed with -o rgbd."""
    vae: Path = Path("runs/vae/last.pt")
    """The action autoencoder checkpoint (scripts/train_vae.py)."""
    ldp: LDPConfig = field(default_factory=lambda: LDP_PRESETS["cpu"])
    """The model and training configuration (starts from the chosen preset)."""
    run: RunConfig = field(default_factory=RunConfig)


def main(args: Args) -> None:
    require_data(args.data)
    cfg = args.ldp
    vae_ckpt = read_checkpoint(args.vae)
    if vae_ckpt["policy_type"] != "vae":
        raise ValueError(f"{args.vae} holds a {vae_ckpt['policy_type']!r} model; --vae needs "
                         f"a 'vae' checkpoint")
    vae = build_model(vae_ckpt)
    model = LatentDiffusionPolicy(cfg, vae.cfg)
    model.load_vae(vae.state_dict())
    result = train_policy(model, cfg, args.data, args.run, config_dict(vae=vae.cfg),
                          periodic_evaluation(args.run))
    print_summary(result)


if __name__ == "__main__":
    cli.run(main, preset_cli(LDP_PRESETS, lambda cfg: Args(ldp=cfg)))
