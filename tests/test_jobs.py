"""The shared episode runner: results arrive once each, a worker killed in the middle of a job
is replaced and its job rerun, and the JSON-lines log survives a torn last line."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import pytest

from fmb_tasks.jobs import JsonlLog, WorkerDiedError, run_jobs, worker_threads


def _square_or_die(job: tuple[int, str]) -> int:
    """Job 3 kills its own worker the first time it runs (a marker file says it did)."""
    number, folder = job
    marker = Path(folder) / f"died-{number}"
    if number == 3 and not marker.exists():
        marker.write_text(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGKILL)
    return number * number


def _always_die(job: int) -> int:
    os.kill(os.getpid(), signal.SIGKILL)
    return job


def _threads(job: int) -> tuple[int, str]:
    import torch

    return torch.get_num_threads(), os.environ.get("OMP_NUM_THREADS", "")


def test_workers_share_the_cores_for_math_threads(monkeypatch) -> None:
    """Each of N workers gets cores // N torch threads (oversubscribed OpenMP threads spin
    and slow inference many times over); a number the user set is kept."""
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    seen: list[tuple[int, str]] = []
    run_jobs([0, 1], _threads, num_workers=2, on_result=lambda job, value: seen.append(value))
    share = worker_threads(2)
    assert share == max(1, (os.cpu_count() or 1) // 2)
    assert seen == [(share, str(share))] * 2
    monkeypatch.setenv("OMP_NUM_THREADS", "2")  # torch caps it at the cores; 2 is safe
    seen.clear()
    run_jobs([0, 1], _threads, num_workers=2, on_result=lambda job, value: seen.append(value))
    assert seen == [(min(2, os.cpu_count() or 1), "2")] * 2


def test_a_killed_worker_is_replaced_and_its_job_rerun(tmp_path: Path) -> None:
    results: dict[int, list[int]] = {}
    jobs = [(n, str(tmp_path)) for n in range(6)]
    run_jobs(jobs, _square_or_die, num_workers=2,
             on_result=lambda job, value: results.setdefault(job[0], []).append(value))
    assert (tmp_path / "died-3").exists()
    assert results == {n: [n * n] for n in range(6)}


def test_workers_that_keep_dying_end_the_run_with_a_clear_error() -> None:
    with pytest.raises(WorkerDiedError, match="died"):
        run_jobs([1, 2], _always_die, num_workers=2, on_result=lambda job, value: None,
                 max_pool_restarts=1)
    with pytest.raises(ValueError, match="num_workers"):
        run_jobs([1], _always_die, num_workers=0, on_result=lambda job, value: None)


def test_jsonl_log_drops_a_torn_last_line_and_refuses_corruption(tmp_path: Path) -> None:
    path = tmp_path / "log.jsonl"
    log = JsonlLog(path, key=lambda record: record["id"])
    log.append({"id": 1, "ok": True})
    log.append({"id": 2, "ok": False})
    with path.open("a") as sink:
        sink.write('{"id": 3, "o')  # a run killed mid-write
    done = log.load()
    assert sorted(done) == [1, 2] and done[2] == {"id": 2, "ok": False}
    assert path.read_text().splitlines() == [json.dumps({"id": 1, "ok": True}),
                                             json.dumps({"id": 2, "ok": False})]
    # A torn first (and only) line: nothing done, the file is emptied.
    path.write_text('{"id": 1')
    assert log.load() == {} and path.read_text() == ""
    path.write_text('{"id": 1\n{"id": 2}\n')
    with pytest.raises(ValueError, match="corrupt"):
        log.load()
