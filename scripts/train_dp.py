"""Train the raw-action Diffusion Policy baseline on FMB rgbd demos.

    python scripts/train_dp.py cpu --data demos/train --dp.obs.proprio-history 20 --run.out runs/dp
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from fmb_tasks import cli
from policies.dp.configuration_dp import DP_PRESETS, DPConfig
from policies.dp.modeling_dp import DiffusionPolicy
from policies.periodic_eval import periodic_evaluation
from policies.training.cli import preset_cli, require_data
from policies.training.training import RunConfig, print_summary, train_policy


@dataclass
class Args:
    data: list[Path] = field(default_factory=list)
    """Demo .h5 files or folders of them, recorded or replayed with -o rgbd."""
    dp: DPConfig = field(default_factory=lambda: DP_PRESETS["cpu"])
    """The model and training configuration (starts from the chosen preset)."""
    run: RunConfig = field(default_factory=RunConfig)


def main(args: Args) -> None:
    require_data(args.data)
    cfg = args.dp
    model = DiffusionPolicy(cfg)
    result = train_policy(model, cfg, args.data, args.run, {},
                          periodic_evaluation(args.run))
    print_summary(result)


if __name__ == "__main__":
    cli.run(main, preset_cli(DP_PRESETS, lambda cfg: Args(dp=cfg)))
