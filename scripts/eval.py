"""Evaluate a policy on FMB's fixed evaluation configs (SR, OE, MTA, TS per split).

    python scripts/eval.py --policy scripted --splits all --num-configs 50 --seeds 0 --out runs/eval
"""

from __future__ import annotations

import json
import signal
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fluid import DEFAULT_SCHEME
from fmb_tasks import cli
from fmb_tasks.evaluation import EvalSettings, evaluate
from fmb_tasks.report import markdown_table
from fmb_tasks.splits import EVAL_SPLITS
from policies.model_env import resolve_env
from policies.registry import POLICIES, make_policy


@dataclass
class Args:
    policy: str
    """Registered policy name (expert, scripted, random) or a checkpoint path."""
    out: Path = Path("runs/eval")
    """Output directory; rerunning with the same settings resumes."""
    splits: list[str] = field(default_factory=lambda: ["all"])
    """in_domain ood_object ood_scene ood_object_scene, or all."""
    num_configs: int = 50
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    num_workers: int = 1
    """Processes (the CPU simulator holds one env per process), or Ray actors."""
    backend: str = "local"
    """local (worker processes on this machine) or ray (one actor per worker on a cluster)."""
    ray_address: str | None = None
    """With --backend ray: HOST:PORT of the cluster's head, auto, or none for a local Ray."""
    obs_mode: str | None = None
    """Observation mode; default: the model's (its config.json's env block), else state."""
    max_steps: int = 300
    fluid: bool = True
    liquid_scheme: str | None = None
    """The liquid solver (fluid.SCHEMES); default: the one the model was trained on, else the
    benchmark's default (fluid.DEFAULT_SCHEME)."""
    allow_other_liquid: bool = False
    """Allow --liquid-scheme to differ from the model's training liquid (a transfer run)."""
    camera_size: int | None = None
    """Camera resolution (px) of rgbd observations; default: the model's, else the env's 128."""
    settle_steps: int = 20
    """End a trial once its outcome is settled: success held this many control steps, or 5% of
    the liquid spilled (0: always run max_steps)."""
    videos_per_split: int = 0
    policy_option: list[str] = field(default_factory=list)
    """KEY=VALUE options for the policy, VALUE read as JSON when it parses (goal=scripted,
    ensemble=false, latency_s=0.1)."""


def parse_options(items: list[str]) -> dict[str, Any]:
    options: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--policy-option takes KEY=VALUE, got {item!r}")
        try:
            options[key] = json.loads(value)
        except json.JSONDecodeError:
            options[key] = value
    return options


def eval_settings(args: Args, splits: tuple[str, ...]) -> EvalSettings:
    """The run's settings: flags left out take the model's own env settings."""
    if args.policy not in POLICIES and not Path(args.policy).exists():
        raise FileNotFoundError(f"--policy {args.policy}: no such checkpoint or model folder; "
                                f"registered policies: {', '.join(POLICIES)}")
    env = resolve_env(args.policy, allow_other_liquid=args.allow_other_liquid,
                      obs_mode=args.obs_mode, camera_size=args.camera_size,
                      liquid_scheme=args.liquid_scheme)
    return EvalSettings(policy=args.policy, splits=splits, num_configs=args.num_configs,
                        seeds=tuple(args.seeds), obs_mode=env["obs_mode"] or "state",
                        max_steps=args.max_steps, fluid=args.fluid,
                        liquid_scheme=env["liquid_scheme"] or DEFAULT_SCHEME,
                        camera_size=env["camera_size"], settle_steps=args.settle_steps,
                        policy_options=parse_options(args.policy_option))


def main(args: Args) -> None:
    # A plain SIGTERM would kill this process and orphan the pool's spawned workers; exiting
    # through SystemExit unwinds the pool, which terminates them.
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    splits = tuple(EVAL_SPLITS) if args.splits == ["all"] else tuple(args.splits)
    settings = eval_settings(args, splits)
    settings.validate()  # every argument, before any worker or progress bar starts
    results = evaluate(settings, args.out, make_policy, num_workers=args.num_workers,
                       videos_per_split=args.videos_per_split, backend=args.backend,
                       ray_address=args.ray_address)
    print(markdown_table(args.policy, results["aggregates"]))
    print(f"\nwrote {args.out}/results.json, table.md, episodes.csv and videos/")


if __name__ == "__main__":
    cli.run(main, Args)
