"""Merge evaluation runs into one table, methods as rows and splits as blocks (paper Table I).

    python scripts/make_table.py runs/*/results.json [--out docs/table1.md]
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import tyro

from fmb_tasks import cli
from fmb_tasks.report import merge_tables


@dataclass
class Args:
    results: tyro.conf.Positional[list[Path]]
    """results.json files of scripts/eval.py runs (or their --out folders)."""
    names: list[str] = field(default_factory=list)
    """Row names, one per results file, in the same order (default: each run's policy)."""
    out: Path | None = None
    """Also write the table to this Markdown file."""


def main(args: Args) -> None:
    paths = [p / "results.json" if p.is_dir() else p for p in args.results]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"no such results file: {', '.join(missing)}")
    table = merge_tables(paths, args.names or None)
    print(table)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(table + "\n")


if __name__ == "__main__":
    cli.run(main, Args)
