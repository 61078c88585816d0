"""The Ray backend of the episode runner, on a real Ray instance started on this machine
(loopback only): the same results as the local backend, an actor killed mid-job loses and
doubles nothing, an evaluation through Ray writes the local run's records and resumes, and a
bad address is one clear error."""

from __future__ import annotations

import os
import sys
import time

import pytest

ray = pytest.importorskip("ray")

from fmb_tasks.evaluation import EvalSettings, evaluate  # noqa: E402
from fmb_tasks.jobs import run_jobs  # noqa: E402
from fmb_tasks.ray_backend import RayBackendError, connect, run_ray_jobs  # noqa: E402
from policies.registry import make_policy  # noqa: E402

START_LOG = "FMB_TEST_RAY_START_LOG"


def _start_ray() -> None:
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             _node_ip_address="127.0.0.1")


@pytest.fixture(scope="module", autouse=True)
def local_cluster(tmp_path_factory):
    # Workers inherit the driver's environment at start-up, and cannot import this test
    # module: its functions travel by value.
    os.environ[START_LOG] = str(tmp_path_factory.mktemp("ray") / "starts.txt")
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    _start_ray()
    yield
    ray.shutdown()


def square_slowly(job: int) -> tuple[int, int]:
    with open(os.environ[START_LOG], "a") as log:
        log.write(f"{job}\n")
    time.sleep(2.0 if job == 0 else 0.2)  # job 0 is long enough to be killed in the middle
    return job * job, os.getpid()


def test_ray_results_match_the_local_backend():
    local, remote = {}, {}
    run_jobs(range(6), square_slowly, 2, lambda j, r: local.__setitem__(j, r[0]))
    run_jobs(range(6), square_slowly, 2, lambda j, r: remote.__setitem__(j, r[0]),
             backend="ray")
    assert remote == local == {j: j * j for j in range(6)}


def test_an_actor_killed_mid_job_reruns_that_job_once():
    results: list[tuple[int, int]] = []
    killed: list[int] = []


    def on_result(job: int, result: tuple[int, int]) -> None:
        results.append((job, result[0]))

    def on_started(actors) -> None:
        time.sleep(1.0)  # both actors are inside a job now
        ray.kill(actors[0])
        killed.append(1)

    run_ray_jobs(range(4), square_slowly, 2, on_result, on_started=on_started)
    assert killed == [1]
    assert sorted(results) == [(j, j * j) for j in range(4)]  # every job once, none twice


def test_evaluation_through_ray_matches_local_and_resumes(tmp_path):
    settings = EvalSettings(policy="scripted", splits=("in_domain",), num_configs=2,
                            seeds=(0,), fluid=False, max_steps=40)
    local = evaluate(settings, tmp_path / "local", make_policy, num_workers=1,
                     videos_per_split=0, failure_frames=0)
    remote = evaluate(settings, tmp_path / "ray", make_policy, num_workers=2,
                      videos_per_split=0, failure_frames=0, backend="ray")
    assert remote["episodes"] == local["episodes"]  # the same records, trial for trial
    # A restarted driver with the same settings and output resumes from the log: nothing runs.
    log = (tmp_path / "ray" / "episodes.jsonl").read_text()
    again = evaluate(settings, tmp_path / "ray", make_policy, num_workers=2,
                     videos_per_split=0, failure_frames=0, backend="ray")
    assert (tmp_path / "ray" / "episodes.jsonl").read_text() == log
    assert again["aggregates"] == remote["aggregates"]


def test_bad_addresses_are_one_clear_error():
    ray.shutdown()
    try:
        with pytest.raises(RayBackendError, match="no Ray cluster reachable at 127.0.0.1:9"):
            connect("127.0.0.1:9")
        with pytest.raises(RayBackendError, match="not HOST:PORT"):
            connect("localhost")
    finally:
        _start_ray()
    with pytest.raises(ValueError, match=r"valid: \['local', 'ray'\]"):
        run_jobs([1], square_slowly, 1, lambda j, r: None, backend="slurm")
