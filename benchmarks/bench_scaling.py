"""Evaluation throughput by backend and worker count, side by side in one run.

    python benchmarks/bench_scaling.py --trials 8 --runs local:1 local:2 ray:2

Every run evaluates the same trials (the scripted policy, in_domain configs 0..N-1, seed 0,
liquid on, state observations) into a fresh folder, with the given backend and number of
workers, and reports wall seconds, trials per hour, trials per worker-hour and the speed-up
against the first run. Worker start-up (env build, liquid kernel compile) is part of the time,
as in a real run; Ray's own start-up is timed apart (``ray start``), since a cluster is up
before a job is submitted to it.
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
    trials: int = 8
    runs: list[str] = field(default_factory=lambda: ["local:1", "local:2", "ray:2"])
    """BACKEND:WORKERS, each evaluated in turn."""
    max_steps: int | None = None
    """Episode length cap (None: the benchmark's episode length)."""


def parse_run(text: str) -> tuple[str, int]:
    backend, _, workers = text.partition(":")
    if backend not in ("local", "ray") or not workers.isdigit() or int(workers) < 1:
        raise ValueError(f"run {text!r} must be BACKEND:WORKERS with BACKEND local or ray, "
                         f"e.g. local:2")
    return backend, int(workers)


def main(args: Args) -> None:
    runs = [parse_run(r) for r in args.runs]
    os.environ.setdefault("LP_NUM_THREADS", "1")
    from fmb_tasks.evaluation import EvalSettings, evaluate
    from policies.registry import make_policy

    options = {} if args.max_steps is None else {"max_steps": args.max_steps}
    settings = EvalSettings(policy="scripted", splits=("in_domain",), num_configs=args.trials,
                            seeds=(0,), obs_mode="state", fluid=True, **options)
    rows = []
    ray_started = False
    with tempfile.TemporaryDirectory() as scratch:
        for k, (backend, workers) in enumerate(runs):
            if backend == "ray" and not ray_started:
                from fmb_tasks.ray_backend import connect

                begin = time.perf_counter()
                connect(None, num_cpus=workers)
                print(f"ray start-up: {time.perf_counter() - begin:.1f} s (not counted)")
                ray_started = True
            begin = time.perf_counter()
            result = evaluate(settings, Path(scratch) / f"run{k}", make_policy,
                              num_workers=workers, videos_per_split=0, failure_frames=0,
                              backend=backend)
            seconds = time.perf_counter() - begin
            trials = len(result["episodes"])
            rows.append((f"{backend}:{workers}", trials, seconds, workers))
    base = rows[0][2]
    print(f"{'run':>9} {'trials':>7} {'seconds':>8} {'trials/h':>9} {'per worker-h':>13} "
          f"{'speed-up':>9}")
    for name, trials, seconds, workers in rows:
        per_hour = trials * 3600.0 / seconds
        print(f"{name:>9} {trials:>7d} {seconds:>8.1f} {per_hour:>9.0f} "
              f"{per_hour / workers:>13.0f} {base / seconds:>9.2f}")


if __name__ == "__main__":
    cli.run(main, Args)
