"""Merge evaluation runs into one table, methods as rows and splits as blocks (paper Table I).

    python scripts/make_table.py runs/*/results.json
"""

from __future__ import annotations

import sys
from pathlib import Path

from fmb_tasks.evaluation import merge_tables


def main(paths: list[str]) -> None:
    if not paths:
        raise SystemExit("usage: python scripts/make_table.py RESULTS.json [RESULTS.json ...]")
    missing = [p for p in paths if not Path(p).is_file()]
    if missing:
        raise SystemExit(f"no such results file: {', '.join(missing)}")
    print(merge_tables([Path(p) for p in paths]))


if __name__ == "__main__":
    main(sys.argv[1:])
