"""One tiny real demo per test session: a scripted episode recorded in rgbd (small sensor
images, no liquid, to keep it fast), with the demo generator's "fmb" keyframes added here from
the gripper command's sign changes (the loader itself never guesses keyframes)."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
from lowlevel_tiny import SENSOR_SIZE


def add_keyframes(h5_path: Path) -> None:
    meta_path = h5_path.with_suffix(".json")
    meta = json.loads(meta_path.read_text())
    with h5py.File(h5_path) as f:
        for episode in meta["episodes"]:
            group = f[f"traj_{episode['episode_id']}"]
            gripper = np.asarray(group["actions"][:, -1])
            tcp = np.asarray(group["obs"]["extra"]["tcp_pose"])
            close = int(np.flatnonzero((gripper[1:] < 0) & (gripper[:-1] > 0))[0]) + 1
            opened = int(np.flatnonzero((gripper[1:] > 0) & (gripper[:-1] < 0))[0]) + 1
            episode["fmb"] = {"keyframes": [
                {"name": "grasp", "step": close, "tcp_pose": tcp[close].tolist()},
                {"name": "place", "step": opened, "tcp_pose": tcp[opened].tolist()}],
                "instruction": "", "split": "train", "scene": "", "cup": {}, "judge": "",
                "screening": {}}
    meta_path.write_text(json.dumps(meta))


@pytest.fixture(scope="session")
def demo_file(tmp_path_factory) -> Path:
    from fmb_tasks.rollout import run_scripted_episode

    out = tmp_path_factory.mktemp("demo")
    result = run_scripted_episode(
        "train", 0, 0, out_dir=out, obs_mode="rgbd", video=False,
        env_kwargs={"fluid": False,
                    "sensor_configs": {"width": SENSOR_SIZE, "height": SENSOR_SIZE}})
    path = Path(result.trajectory)
    add_keyframes(path)
    return path
