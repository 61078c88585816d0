"""The Ray backend of :func:`fmb_tasks.jobs.run_jobs`: the same jobs, on a Ray cluster.

One actor per worker runs one job at a time and keeps whatever its process caches between
jobs (the env and its compiled liquid solver), as the local worker processes do. Results come
back to the driver, which hands them to the same ``on_result`` (the same JSON-lines logs), so
a Ray run and a local run with the same settings write the same records. An actor that dies in
the middle of a job (its node lost, killed, out of memory) is replaced and that job runs again
on the new one; nothing is counted twice because only the driver appends to the logs, and a
driver that dies resumes from them like a local run.
"""

from __future__ import annotations

import socket
from collections.abc import Callable, Iterable
from typing import Any


class WorkerDiedError(RuntimeError):
    """Workers kept dying: the same jobs broke the local pool, or killed Ray actors, more than
    the allowed number of restarts. Raised by both backends of ``fmb_tasks.jobs.run_jobs``."""


class RayBackendError(RuntimeError):
    """The cluster cannot be used: not installed, unreachable, or another Ray version."""


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """Fail in seconds, not after Ray's long connection retries, when nothing listens at
    ``host:port``."""
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise RayBackendError(f"--ray-address {address!r} is not HOST:PORT (or 'auto', or "
                              f"empty for a local cluster)")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s):
            pass
    except OSError as error:
        raise RayBackendError(f"no Ray cluster reachable at {address} ({error}); start one "
                              f"with `ray start --head` there, or pass --ray-address auto on "
                              f"a cluster node") from None


def connect(address: str | None, num_cpus: int | None = None) -> None:
    """Join the cluster at ``address`` ("auto": the one this node belongs to), or start a
    local one (``None``) with ``num_cpus``. Already connected: nothing to do."""
    try:
        import ray
    except ImportError:
        raise RayBackendError("the ray backend needs Ray: pip install 'fetch-my-beer[cluster]'"
                              ) from None
    if ray.is_initialized():
        return
    if address not in (None, "", "auto"):
        _check_reachable(address.removeprefix("ray://"))
    kwargs: dict[str, Any] = dict(include_dashboard=False, log_to_driver=False)
    try:
        if address in (None, ""):
            ray.init(num_cpus=num_cpus, **kwargs)
        else:
            ray.init(address=address, **kwargs)
    except ConnectionError as error:
        raise RayBackendError(f"could not join the Ray cluster at {address!r}: "
                              f"{str(error).splitlines()[0][:200]}") from None
    except RuntimeError as error:
        text = str(error)
        if "version" in text.lower():
            raise RayBackendError(f"Ray version mismatch with the cluster at {address!r}: "
                                  f"{text.splitlines()[0][:200]}; install the cluster's Ray "
                                  f"version here (this one: {ray.__version__})") from None
        raise


class _Worker:
    """One actor: runs ``work(job)``; module-level caches in ``work``'s module persist in the
    actor's process between jobs."""

    def __init__(self, work: Callable[[Any], Any]) -> None:
        self.work = work

    def run(self, job: Any) -> Any:
        return self.work(job)

    def pid(self) -> int:
        import os

        return os.getpid()


def run_ray_jobs(jobs: Iterable[Any], work: Callable[[Any], Any], num_workers: int,
                 on_result: Callable[[Any, Any], None], address: str | None = None,
                 num_cpus_per_worker: float = 1.0, num_gpus_per_worker: float = 0.0,
                 max_actor_restarts: int = 3, on_started: Callable[[list], None] | None = None
                 ) -> None:
    """``work(job)`` for every job on ``num_workers`` actors, ``on_result(job, result)`` here
    as each job ends. ``on_started(actors)`` (tests) is called once the first jobs run."""
    import ray
    from ray.exceptions import RayActorError

    queue = list(jobs)
    if not queue:
        return
    connect(address, num_cpus=None if address else max(1, num_workers))
    actor_class = ray.remote(num_cpus=num_cpus_per_worker, num_gpus=num_gpus_per_worker,
                             max_restarts=0)(_Worker)
    idle = [actor_class.remote(work) for _ in range(min(num_workers, len(queue)))]
    running: dict[Any, tuple[Any, Any]] = {}  # object ref -> (job, actor)
    deaths = 0
    started = False
    try:
        while queue or running:
            while queue and idle:
                actor = idle.pop(0)
                job = queue.pop(0)
                running[actor.run.remote(job)] = (job, actor)
            if not started and on_started is not None:
                started = True
                on_started([actor for _, actor in running.values()])
            (ref,), _ = ray.wait(list(running), num_returns=1)
            job, actor = running.pop(ref)
            try:
                result = ray.get(ref)
            except RayActorError as error:
                deaths += 1
                if deaths > max_actor_restarts:
                    raise WorkerDiedError(f"Ray actors died {deaths} times; {len(queue) + 1} "
                                          f"jobs did not finish") from error
                queue.insert(0, job)  # rerun it on a fresh actor
                idle.append(actor_class.remote(work))
                continue
            on_result(job, result)
            idle.append(actor)
    finally:
        for actor in idle + [a for _, a in running.values()]:
            ray.kill(actor)
