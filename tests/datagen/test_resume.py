"""A worker killed in the middle of an episode: the episode reruns in a new worker, and the
dataset ends with every episode logged once and every accepted demo on disk once."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import h5py

from fmb_tasks.datagen.pipeline import GenerationSettings, generate

SETTINGS = GenerationSettings(split="train", num_episodes=2, seed=0, particle_spacing=0.007,
                              obs_mode="state")


def _kill_first_worker_mid_episode(out: Path, killed: list[int], delay_s: float) -> None:
    deadline = time.time() + 600
    while time.time() < deadline:
        markers = sorted((out / "in_flight").glob("ep_*.pid")) if out.exists() else []
        if markers:
            time.sleep(delay_s)  # into the episode: past the reset, in planning or screening
            try:
                pid = int(markers[0].read_text())
                os.kill(pid, signal.SIGKILL)
            except (FileNotFoundError, ValueError, ProcessLookupError):
                continue  # that episode ended first; kill the next one
            killed.append(pid)
            return
        time.sleep(0.2)


def test_generation_survives_a_worker_killed_mid_episode(tmp_path: Path) -> None:
    out = tmp_path / "demos"
    killed: list[int] = []
    killer = threading.Thread(target=_kill_first_worker_mid_episode, args=(out, killed, 2.0))
    killer.start()
    summary = generate(SETTINGS, out, num_workers=2, progress=False)
    killer.join()
    assert killed, "no worker was killed"
    lines = (out / "log.jsonl").read_text().splitlines()
    logged = [json.loads(line)["index"] for line in lines]
    assert sorted(logged) == [0, 1]  # every episode once: none lost, none twice
    accepted = [json.loads(line) for line in lines if json.loads(line)["accepted"]]
    assert summary["accepted"] == len(accepted) >= 1
    files = sorted(p.name for p in (out / "episodes").glob("*.h5"))
    assert files == sorted(Path(log["file"]).name for log in accepted)
    assert not list((out / "episodes").glob("*.tmp.*"))
    with h5py.File(out / "trajectory.h5") as f:
        assert len(f.keys()) == len(accepted)
    assert not list((out / "in_flight").glob("*.pid"))
