"""Evaluation and training throughput by backend, workers and processes, side by side.

    python benchmarks/bench_scaling.py --trials 8 --runs local:1 local:2 ray:2
    python benchmarks/bench_scaling.py --runs --train-data DEMOS --train-vae runs/vae/last.pt

Every run evaluates the same trials (the scripted policy, in_domain configs 0..N-1, seed 0,
liquid on, state observations) into a fresh folder, with the given backend and number of
workers, and reports wall seconds, trials per hour, trials per worker-hour and the speed-up
against the first run. Worker start-up (env build, liquid kernel compile) is part of the time,
as in a real run; Ray's own start-up is timed apart (``ray start``), since a cluster is up
before a job is submitted to it.

With ``--train-data`` and ``--train-vae`` it also trains the LDP (proprio preset) for
``--train-steps`` steps in one process (all cores as torch threads) and under ``torchrun`` with
2 processes (one thread each), and reports optimizer steps per second from the trainers'
metrics (start-up excluded: the first step is not counted).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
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
    train_data: Path | None = None
    """Demo folder for the training comparison (off without it)."""
    train_vae: Path | None = None
    """The VAE checkpoint the LDP trains on."""
    train_steps: int = 30


def parse_run(text: str) -> tuple[str, int]:
    backend, _, workers = text.partition(":")
    if backend not in ("local", "ray") or not workers.isdigit() or int(workers) < 1:
        raise ValueError(f"run {text!r} must be BACKEND:WORKERS with BACKEND local or ray, "
                         f"e.g. local:2")
    return backend, int(workers)


def train_comparison(args: Args, scratch: Path) -> None:
    script = str(Path(__file__).resolve().parents[1] / "scripts" / "train_ldp.py")
    common = ["proprio", "--data", str(args.train_data), "--vae", str(args.train_vae),
              "--run.max-steps", str(args.train_steps), "--ldp.train.epochs", "1000"]
    cores = os.cpu_count() or 1
    setups = {
        f"1 process x {cores} threads": ([sys.executable, script], {"OMP_NUM_THREADS": str(cores)}),
        f"torchrun {cores} x 1 thread": ([sys.executable, "-m", "torch.distributed.run",
                                           "--standalone", "--nproc_per_node", str(cores),
                                           script], {"OMP_NUM_THREADS": "1"}),
    }
    rows = []
    for k, (name, (command, env)) in enumerate(setups.items()):
        out = scratch / f"train{k}"
        begin = time.perf_counter()
        subprocess.run([*command, *common, "--run.out", str(out)], check=True,
                       env={**os.environ, **env}, capture_output=True, text=True)
        wall = time.perf_counter() - begin
        times = [json.loads(line)["time"] for line in (out / "metrics.jsonl").open()]
        rate = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 else 0.0
        rows.append((name, rate, wall))
    print(f"\nLDP proprio training, global batch unchanged, {args.train_steps} steps")
    print(f"{'setup':>26} {'steps/s':>8} {'wall (s)':>9} {'speed-up':>9}")
    for name, rate, wall in rows:
        print(f"{name:>26} {rate:>8.2f} {wall:>9.1f} {rate / rows[0][1]:>9.2f}")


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
        if rows:
            print(f"{'run':>9} {'trials':>7} {'seconds':>8} {'trials/h':>9} "
                  f"{'per worker-h':>13} {'speed-up':>9}")
        for name, trials, seconds, workers in rows:
            per_hour = trials * 3600.0 / seconds
            print(f"{name:>9} {trials:>7d} {seconds:>8.1f} {per_hour:>9.0f} "
                  f"{per_hour / workers:>13.0f} {rows[0][2] / seconds:>9.2f}")
        if args.train_data is not None and args.train_vae is not None:
            train_comparison(args, Path(scratch))


if __name__ == "__main__":
    cli.run(main, Args)
