"""Merge evaluation runs into one table, methods as rows and splits as blocks (paper Table I).

    python scripts/make_table.py runs/*/results.json [--out docs/table1.md]
    python scripts/make_table.py runs/ldp_s0 runs/ldp_s1 runs/expert --names LDP LDP expert \
        --per-seed --plot docs/figures/table1

Rates are % of all trials with a Wilson 95% interval, ``76.0 [62.6, 85.7]``; OE, MTA and TS
the mean over successful trials with a 95% bootstrap interval. Files given the same name
(``--names``, else each run's policy) pool their trials into one row: one file per seed, or
one per split, make one row. ``--per-seed`` adds a row per seed under each row. ``--plot DIR``
writes DIR/success_rate.png (SR per split with its interval, one bar per row) and
DIR/tilt_spill.png (histograms of every trial's peak tilt and spill fraction, one line per row).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tyro

from fmb_tasks import cli
from fmb_tasks.report import aggregate_records, merge_tables, pooled_runs
from fmb_tasks.splits import EVAL_SPLITS


@dataclass
class Args:
    results: tyro.conf.Positional[list[Path]]
    """results.json files of scripts/eval.py runs (or their --out folders)."""
    names: list[str] = field(default_factory=list)
    """Row names, one per results file, in the same order (default: each run's policy);
    files with the same name pool into one row."""
    per_seed: bool = False
    """Add a row per seed under each row."""
    out: Path | None = None
    """Also write the table to this Markdown file."""
    plot: Path | None = None
    """Write success_rate.png and tilt_spill.png into this folder."""


Rows = list[tuple[str, list[dict[str, Any]]]]


def plot_success_rates(rows: Rows, path: Path) -> None:
    """Grouped bars: SR per split, one bar per row, Wilson 95% interval as error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    aggregates = [aggregate_records(records) for _, records in rows]
    splits = [s for s in EVAL_SPLITS if any(s in a for a in aggregates)]
    width = 0.8 / len(rows)
    fig, ax = plt.subplots(figsize=(max(5.0, 1.2 + 1.6 * len(splits) * max(1, len(rows) / 3)),
                                    3.8), dpi=150)
    for i, ((name, _), agg) in enumerate(zip(rows, aggregates)):
        xs, ys, lows, highs = [], [], [], []
        for j, split in enumerate(splits):
            if split not in agg:
                continue
            stat = agg[split]["summary"]["success_rate"]
            xs.append(j - 0.4 + width * (i + 0.5))
            ys.append(stat["mean"])
            lows.append(stat["mean"] - stat["low"])
            highs.append(stat["high"] - stat["mean"])
        ax.bar(xs, ys, width * 0.9, yerr=np.array([lows, highs]), capsize=3, label=name,
               error_kw={"elinewidth": 1})
    ax.set_xticks(range(len(splits)), splits)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 105)
    ax.set_title("SR per split, Wilson 95% interval over all trials", fontsize=9)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.1),
              ncol=min(len(rows), 3), frameon=False)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def plot_tilt_and_spill(rows: Rows, path: Path) -> None:
    """Histograms of each trial's peak tilt (deg) and spill (%), all splits, one line per
    row. Bins are shared and heights are % of the row's trials, so rows with different trial
    counts compare; the log axis keeps the rare large values (the failures) visible."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.ticker import FuncFormatter

    tilts = [np.array([r["max_tilt_deg"] for r in records], dtype=float) for _, records in rows]
    spills = [100 * np.array([r["spill_fraction"] for r in records], dtype=float)
              for _, records in rows]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), dpi=150)
    for ax, series, label, limit in ((axes[0], tilts, "peak tilt (deg)", 45.0),
                                     (axes[1], spills, "spill (% of the liquid)", 5.0)):
        finite = np.concatenate([s[np.isfinite(s)] for s in series] or [np.zeros(0)])
        top = max(float(finite.max()) if finite.size else 1.0, limit * 1.1)
        bins = np.linspace(0.0, top, 31)
        for (name, _), values in zip(rows, series):
            kept = values[np.isfinite(values)]
            ax.hist(kept, bins=bins, weights=np.full(kept.size, 100.0 / max(kept.size, 1)),
                    histtype="step", linewidth=1.5, label=f"{name} ({values.size} trials)")
        ax.axvline(limit, color="grey", linestyle="--", linewidth=1)
        ax.set_xlabel(label)
        ax.set_ylabel("% of the row's trials")
        ax.set_yscale("log")
        ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        ax.grid(alpha=0.3)
    axes[0].set_title("peak tilt per trial (dashed: 45°, knocked over)", fontsize=9)
    axes[1].set_title("spill per trial (dashed: 5%, the success limit)", fontsize=9)
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def main(args: Args) -> None:
    paths = [p / "results.json" if p.is_dir() else p for p in args.results]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"no such results file: {', '.join(missing)}")
    names = args.names or None
    table = merge_tables(paths, names, per_seed=args.per_seed)
    print(table)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(table + "\n")
    if args.plot is not None:
        rows = pooled_runs(paths, names)
        plot_success_rates(rows, args.plot / "success_rate.png")
        plot_tilt_and_spill(rows, args.plot / "tilt_spill.png")
        print(f"\nwrote {args.plot}/success_rate.png and {args.plot}/tilt_spill.png")


if __name__ == "__main__":
    cli.run(main, Args)
