"""How the failed trials of an evaluation failed, per split, from its episodes.jsonl.

    python scripts/failure_report.py runs/eval_ldp/episodes.jsonl

Classes, in order (the first that applies): knocked over before a grasp (never grasped, peak
tilt over 45 deg); never grasped; grasped but not placed (dropped or never reached the
platform); placed but spilled 5% or more; placed but not upright or not released/static.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import tyro

from fmb_tasks import cli
from fmb_tasks.evaluation import failure_modes, failure_table
from fmb_tasks.jobs import JsonlLog


@dataclass
class Args:
    log: tyro.conf.Positional[Path]
    """An evaluation's episodes.jsonl."""


def main(args: Args) -> None:
    if not args.log.is_file():
        raise FileNotFoundError(f"no evaluation log {args.log} (scripts/eval.py writes "
                                f"episodes.jsonl in its --out folder)")
    records = list(JsonlLog(args.log, key=lambda r: (r["split"], r["seed"],
                                                     r["config_index"])).load().values())
    print(failure_table(failure_modes(records)))


if __name__ == "__main__":
    cli.run(main, Args)
