"""Demo generation throughput and where its time goes, per stage, for several obs modes side by
side in one run (same episodes, same machine state).

    python benchmarks/bench_datagen.py --episodes 6 --obs-modes state rgbd
    python benchmarks/bench_datagen.py --episodes 12 --num-workers 2 --obs-modes rgbd

Each obs mode generates the same episodes into a temporary folder; the table gives seconds per
episode per worker for every stage (from the generation log), the accepted demos per hour and
per worker-hour, MB per demo, and each mode's time relative to the first. The first episode of
each worker includes its start-up (env build, liquid kernel compile), as in a real run.
"""

from __future__ import annotations

import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from fmb_tasks import cli


@dataclass
class Args:
    episodes: int = 6
    num_workers: int = 1
    obs_modes: list[str] = field(default_factory=lambda: ["state", "rgbd"])
    image_size: int = 64
    split: str = "train"
    seed: int = 0
    keep: Path | None = None
    """Keep the generated folders here instead of a temporary directory."""


def main(args: Args) -> None:
    os.environ.setdefault("LP_NUM_THREADS", "1")
    from fmb_tasks.datagen.dataset_summary import summarize_dataset
    from fmb_tasks.datagen.pipeline import GenerationSettings, generate

    root = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="fmb-bench-datagen-"))
    rows = []
    for mode in args.obs_modes:
        settings = GenerationSettings(split=args.split, num_episodes=args.episodes,
                                      seed=args.seed, obs_mode=mode,
                                      image_size=args.image_size)
        settings.validate()
        out = root / f"{mode}-{args.image_size}"
        start = time.perf_counter()
        summary = generate(settings, out, num_workers=args.num_workers, progress=False)
        wall = time.perf_counter() - start
        info = summarize_dataset(out)
        rows.append((mode, wall, summary, info))
    stages = sorted({s for _, _, _, info in rows for s in info["stage_seconds_per_episode"]})
    print(f"{args.episodes} episodes of {args.split}, seed {args.seed}, "
          f"{args.num_workers} worker(s), images {args.image_size}px\n")
    print("| stage (s per episode per worker) | " + " | ".join(m for m, *_ in rows) + " |")
    print("|---|" + "---|" * len(rows))
    for stage in stages:
        values = [info["stage_seconds_per_episode"].get(stage, 0.0) for *_, info in rows]
        print(f"| {stage} | " + " | ".join(f"{v:.2f}" for v in values) + " |")
    print("| **all** | " + " | ".join(f"{info['seconds_per_episode']:.2f}"
                                      for *_, info in rows) + " |")
    print("| accepted / episodes | " + " | ".join(f"{s['accepted']}/{s['episodes']}"
                                               for _, _, s, _ in rows) + " |")
    print("| demos per hour (wall) | " + " | ".join(f"{3600 * s['accepted'] / w:.0f}"
                                                  for _, w, s, _ in rows) + " |")
    print("| demos per worker-hour | " + " | ".join(f"{info['demos_per_worker_hour']:.0f}"
                                                  for *_, info in rows) + " |")
    print("| MB per demo | " + " | ".join(f"{info['megabytes_per_demo']:.2f}"
                                         for *_, info in rows) + " |")
    base = rows[0][1]
    print("| wall time / first mode's | " + " | ".join(f"{w / base:.2f}" for _, w, _, _ in rows)
          + " |")
    print(f"\nfolders: {root}")


if __name__ == "__main__":
    cli.run(main, Args)
