"""Run independent episodes (demo generation, evaluation trials) in worker processes, resumably.

One runner for every job of that kind: ``run_jobs`` hands jobs to spawned worker processes (the
CPU simulator holds one env per process, and each worker keeps its env and compiled liquid
solver between jobs), calls ``on_result`` in the parent as each job finishes, and survives
workers that die: a worker killed in the middle of a job (out of memory, a segfault, a kill)
breaks the pool, which is rebuilt, and every job that had not returned runs again. The parent
appends each result to a JSON-lines log as it arrives (``JsonlLog``), so a run that is itself
killed resumes from the log: nothing finished is lost and nothing is counted twice.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import sys
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any, TypeVar

from fmb_tasks.ray_backend import WorkerDiedError

Job = TypeVar("Job")
Result = TypeVar("Result")


BACKENDS = ("local", "ray")


def check_backend(backend: str) -> None:
    if backend not in BACKENDS:
        raise ValueError(f"backend {backend!r} invalid; valid: {list(BACKENDS)}")


def run_jobs(jobs: Iterable[Job], work: Callable[[Job], Result], num_workers: int,
             on_result: Callable[[Job, Result], None], max_pool_restarts: int = 3,
             backend: str = "local", ray_address: str | None = None) -> None:
    """``work(job)`` for every job, ``on_result(job, result)`` in this process as each ends.

    ``backend="local"``: ``num_workers == 1`` runs in this process; otherwise each of
    ``num_workers`` spawned processes runs one job at a time. ``backend="ray"``: one Ray
    actor per worker on the cluster at ``ray_address`` (None: a local cluster; see
    :mod:`fmb_tasks.ray_backend`). ``work`` must be importable (a module-level function).
    """
    if num_workers < 1:
        raise ValueError(f"num_workers must be >= 1, got {num_workers}")
    check_backend(backend)
    if backend == "ray":
        from fmb_tasks.ray_backend import run_ray_jobs

        run_ray_jobs(jobs, work, num_workers, on_result, address=ray_address,
                     max_actor_restarts=max_pool_restarts)
        return
    unfinished = list(jobs)
    if num_workers == 1:
        for job in unfinished:
            on_result(job, work(job))
        return
    restarts = 0
    while unfinished:
        try:
            _run_pool(unfinished, work, num_workers, on_result)
        except BrokenProcessPool as error:
            restarts += 1
            if restarts > max_pool_restarts:
                raise WorkerDiedError(f"worker processes died {restarts} times; "
                                      f"{len(unfinished)} jobs did not finish") from error


THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def worker_threads(num_workers: int) -> int:
    """Math-library threads per worker process: the machine's cores shared out."""
    return max(1, (os.cpu_count() or 1) // num_workers)


def limit_threads(threads: int) -> None:
    """Worker initializer: at most ``threads`` OpenMP/BLAS threads in this process, unless the
    user chose a number (``OMP_NUM_THREADS`` set before the run).

    N workers that each start one torch thread per core oversubscribe the machine, and OpenMP
    threads that spin-wait for cores others hold make a policy's inference many times slower:
    a load that depends on the number of workers, which a fixed-latency executor then runs
    into at every step."""
    if os.environ.get("OMP_NUM_THREADS"):
        threads = int(os.environ["OMP_NUM_THREADS"])
    for name in THREAD_VARIABLES:
        os.environ.setdefault(name, str(threads))
    torch = sys.modules.get("torch")  # already imported: set its pool too
    if torch is not None:
        torch.set_num_threads(threads)


def _run_pool(unfinished: list[Job], work: Callable[[Job], Result], num_workers: int,
              on_result: Callable[[Job, Result], None]) -> None:
    """Run ``unfinished`` in one pool, removing each job from it as its result is handled."""
    with ProcessPoolExecutor(max_workers=min(num_workers, len(unfinished)),
                             mp_context=mp.get_context("spawn"), initializer=limit_threads,
                             initargs=(worker_threads(num_workers),)) as pool:
        queue = list(unfinished)
        running: dict[Future, Job] = {}

        def fill() -> None:
            # Only as many jobs in flight as workers: a broken pool then reruns at most those.
            while queue and len(running) < num_workers:
                job = queue.pop(0)
                running[pool.submit(work, job)] = job

        fill()
        while running:
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in done:
                job = running.pop(future)
                result = future.result()  # raises BrokenProcessPool if a worker died
                unfinished.remove(job)
                on_result(job, result)
            fill()


class JsonlLog:
    """An append-only log of finished jobs, one JSON object per line, keyed by ``key``.

    A run killed while writing leaves a torn last line: reading drops it (that job reruns) and
    rewrites the file without it. A torn line anywhere else is corruption and raises."""

    def __init__(self, path: Path, key: Callable[[dict[str, Any]], Any]) -> None:
        self.path = Path(path)
        self.key = key

    def load(self) -> dict[Any, dict[str, Any]]:
        done: dict[Any, dict[str, Any]] = {}
        if not self.path.exists():
            return done
        lines = self.path.read_text().splitlines()
        kept = []
        for number, line in enumerate(lines):
            if not line.strip():
                continue
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                if number != len(lines) - 1:
                    raise ValueError(f"{self.path}: line {number + 1} is not JSON; the log is "
                                     f"corrupt (only a torn last line is repaired)") from None
                self.path.write_text("".join(f"{k}\n" for k in kept))
                break
            kept.append(line)
            done[self.key(record)] = record
        return done

    def append(self, record: dict[str, Any]) -> None:
        with self.path.open("a") as sink:
            sink.write(json.dumps(record) + "\n")
            sink.flush()
