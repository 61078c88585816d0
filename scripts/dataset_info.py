"""Summarise an FMB demo dataset: demos, the acceptance funnel per stage, demos per hour,
seconds per stage, size on disk, and observation keys and shapes.

    python scripts/dataset_info.py ~/.cache/fmb/data/demos/train-rgbd-64
    python scripts/dataset_info.py DIR --json          # the same as JSON
"""

from __future__ import annotations

import contextlib
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import tyro

# Importing the task stack prints Taichi's banner on stdout; it goes to stderr, so --json
# output is JSON alone.
with contextlib.redirect_stdout(sys.stderr):
    from fmb_tasks import cli


@dataclass
class Args:
    folder: tyro.conf.Positional[Path]
    """A dataset folder written by scripts/generate_demos.py."""
    json: bool = False
    """Print the summary as JSON."""


def main(args: Args) -> None:
    from fmb_tasks.datagen.dataset_summary import format_summary, summarize_dataset

    summary = summarize_dataset(args.folder)
    print(json.dumps(summary, indent=2) if args.json else format_summary(summary))


if __name__ == "__main__":
    cli.run(main, Args)
