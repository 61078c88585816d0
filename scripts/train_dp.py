"""Train the raw-action Diffusion Policy baseline on FMB rgbd demos.

    python scripts/train_dp.py cpu --data demos/train --dp.obs.proprio-history 20 --run.out runs/dp
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import tyro

from fmb_tasks import cli
from policies.dp.configuration_dp import DP_PRESETS, DPConfig
from policies.dp.modeling_dp import DiffusionPolicy
from policies.periodic_eval import periodic_evaluation
from policies.training.training import RunConfig, print_summary, train_policy


@dataclass
class Args:
    data: list[Path] = field(default_factory=list)
    """Demo .h5 files or folders of them, recorded or replayed with -o rgbd."""
    dp: DPConfig = field(default_factory=lambda: DP_PRESETS["cpu"])
    """The model and training configuration (starts from the chosen preset)."""
    run: RunConfig = field(default_factory=RunConfig)


def main(args: Args) -> None:
    if not args.data:
        raise ValueError("--data needs one or more demo .h5 files or folders")
    cfg = args.dp
    model = DiffusionPolicy(cfg)
    result = train_policy(model, cfg, args.data, args.run, {},
                          periodic_evaluation(args.run))
    print_summary(result)


if __name__ == "__main__":
    # The first argument names the preset; options override its fields.
    cli.run(main, lambda: tyro.extras.overridable_config_cli(
        {name: (f"the {name} configuration", Args(dp=cfg)) for name, cfg in DP_PRESETS.items()}))
