"""Success rate against the number of training demos, from evaluation results: a PNG plot and a
markdown table.

    python scripts/learning_curve.py --out docs/learning_curve.png \
        --run "low level (oracle goal)" 50 runs/eval_ldp50/results.json \
              "low level (oracle goal)" 100 runs/eval_ldp100/results.json \
              "RVT-style + LDP" 100 runs/eval_hier100/results.json

Each ``LABEL DEMOS RESULTS`` triple after the one ``--run`` adds one point to the curve named
LABEL; the split is ``--split`` (in_domain by default). SR is pooled over the file's trials
(all seeds) and drawn with its Wilson 95% interval. A results file evaluated on fewer than 50
configs is drawn hollow and marked "smoke" in the table.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from fmb_tasks import cli
from fmb_tasks.stats import wilson_interval


@dataclass
class Args:
    run: list[tuple[str, int, Path]] = field(default_factory=list)
    """LABEL DEMOS RESULTS.json, once per point."""
    out: Path = Path("learning_curve.png")
    split: str = "in_domain"


def read_point(path: Path, split: str) -> tuple[float, float, float, int]:
    """SR (%) of ``split`` pooled over all trials, its Wilson 95% interval (%), and trials."""
    if not path.is_file():
        raise FileNotFoundError(f"no results file {path} (scripts/eval.py writes results.json)")
    data = json.loads(path.read_text())
    if split not in data["aggregates"]:
        raise ValueError(f"{path} has no {split!r} results; it has "
                         f"{', '.join(data['aggregates'])}")
    # From the per-seed counts, which results files older than the pooled summary have too.
    seeds = data["aggregates"][split]["per_seed"].values()
    trials = sum(seed["trials"] for seed in seeds)
    successes = sum(seed["successes"] for seed in seeds)
    low, high = wilson_interval(successes, trials)
    return 100.0 * successes / trials, 100.0 * low, 100.0 * high, trials


def main(args: Args) -> None:
    if not args.run:
        raise ValueError("give one or more --run LABEL DEMOS RESULTS.json")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves: dict[str, list[tuple[int, float, float, float, int]]] = {}
    for label, demos, path in args.run:
        curves.setdefault(label, []).append((int(demos), *read_point(Path(path), args.split)))
    all_demos = [p[0] for points in curves.values() for p in points]
    # Curves sharing a demo count are dodged sideways so their bars do not hide each other.
    dodge = 0.012 * max(max(all_demos) - min(all_demos), 1)
    fig, ax = plt.subplots(figsize=(5.5, 3.6), dpi=150)
    rows = ["| method | demos | SR (%) [Wilson 95%] | trials |", "|---|---|---|---|"]
    for i, (label, points) in enumerate(curves.items()):
        points.sort()
        shift = dodge * (i - (len(curves) - 1) / 2)
        xs, ys = [p[0] + shift for p in points], [p[1] for p in points]
        line, = ax.plot(xs, ys, "-", label=label)
        for demos, rate, low, high, trials in points:
            full = trials >= 50
            ax.errorbar(demos + shift, rate, yerr=[[rate - low], [high - rate]], fmt="o", capsize=3,
                        color=line.get_color(),
                        markerfacecolor=line.get_color() if full else "white")
            rows.append(f"| {label} | {demos} | {rate:.1f} [{low:.1f}, {high:.1f}] | {trials}"
                        f"{'' if full else ' (smoke)'} |")
    ax.set_xlabel("training demos")
    ax.set_ylabel(f"{args.split} success rate (%)")
    ax.set_title("bars: Wilson 95% interval over the trials", fontsize=8)
    ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out)
    table = "\n".join(rows)
    args.out.with_suffix(".md").write_text(table + "\n")
    print(table)
    print(f"\nwrote {args.out} and {args.out.with_suffix('.md')}")


if __name__ == "__main__":
    cli.run(main, Args)
