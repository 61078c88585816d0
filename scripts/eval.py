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

from fmb_tasks import cli
from fmb_tasks.evaluation import EvalSettings, evaluate
from fmb_tasks.report import markdown_table
from fmb_tasks.splits import EVAL_SPLITS
from policies.registry import make_policy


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
    obs_mode: str = "state"
    max_steps: int = 300
    fluid: bool = True
    liquid_scheme: str = "pbf"
    """The liquid solver: pbf (the benchmark's default) or wcsph (pressure forces; closer to
    sloshing theory, about twice the cost)."""
    image_size: int | None = None
    """Camera resolution (px) of rgbd observations; match the demos a policy was trained on
    (the generator's default is 64). Default: the env's 128."""
    videos_per_split: int = 2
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


def main(args: Args) -> None:
    # A plain SIGTERM would kill this process and orphan the pool's spawned workers; exiting
    # through SystemExit unwinds the pool, which terminates them.
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    splits = tuple(EVAL_SPLITS) if args.splits == ["all"] else tuple(args.splits)
    settings = EvalSettings(policy=args.policy, splits=splits, num_configs=args.num_configs,
                            seeds=tuple(args.seeds), obs_mode=args.obs_mode,
                            max_steps=args.max_steps, fluid=args.fluid,
                            liquid_scheme=args.liquid_scheme, image_size=args.image_size,
                            policy_options=parse_options(args.policy_option))
    results = evaluate(settings, args.out, make_policy, num_workers=args.num_workers,
                       videos_per_split=args.videos_per_split, backend=args.backend,
                       ray_address=args.ray_address)
    print(markdown_table(args.policy, results["aggregates"]))
    print(f"\nwrote {args.out}/results.json, table.md, episodes.csv and videos/")


if __name__ == "__main__":
    cli.run(main, Args)
