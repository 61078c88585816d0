"""End to end: a recorded scripted episode succeeds and replays through fmb_tasks.replay."""

from __future__ import annotations

import json
import subprocess
import sys

import h5py
import numpy as np

from fmb_tasks.rollout import record_episode
from policies.scripted import ScriptedPolicy


def test_scripted_episode_records_and_replays_from_env_states(tmp_path):
    result = record_episode(ScriptedPolicy(), "in_domain", config_index=0, seed=0, out_dir=tmp_path,
                                  obs_mode="state", video=False,
                                  env_kwargs={"fluid": False})
    # The scripted reference solves this config; its scores are finite and plausible.
    assert result.success and result.ever_grasped
    assert 0 < result.orientation_error < 1.0 and result.max_tilt_deg < 15.0
    assert result.trajectory_smoothness > 0
    metrics_file = tmp_path / "in_domain_cfg00_seed0.metrics.json"
    assert json.loads(metrics_file.read_text())["success"] is True

    traj = tmp_path / "in_domain_cfg00_seed0.h5"
    meta = json.loads(traj.with_suffix(".json").read_text())
    assert meta["env_info"]["env_id"] == "FMB-CupTransport-v1"
    assert meta["env_info"]["env_kwargs"]["split"] == "in_domain"
    assert meta["env_info"]["env_kwargs"]["fluid"] is False  # given, and kept
    assert meta["env_info"]["env_kwargs"]["fluid_two_way"] is True  # a default, recorded
    assert meta["episodes"][0]["reset_kwargs"]["options"]["config_index"] == 0
    with h5py.File(traj) as f:
        group = f["traj_0"]
        assert "task" in group["env_states"], "task accumulators are part of the env state"
        recorded_success = np.asarray(group["success"])
        recorded_cup = np.asarray(group["env_states"]["actors"]["cup"])
        recorded_acc = np.asarray(group["env_states"]["task"]["accumulators"])
        actions = np.asarray(group["actions"])
    assert recorded_success[-1] and actions.shape[1] == 7

    out = subprocess.run(
        [sys.executable, "-m", "fmb_tasks.replay", "--traj-path", str(traj), "--use-env-states",
         "-o", "state", "--save-traj"],
        capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    replayed = list(tmp_path.glob("in_domain_cfg00_seed0.state.*.h5"))
    assert len(replayed) == 1, out.stdout[-2000:]
    with h5py.File(replayed[0]) as f:
        group = f["traj_0"]
        assert np.asarray(group["success"])[-1]
        assert np.asarray(group["obs"]).shape[0] == actions.shape[0] + 1
        # Step 0 is the true initial state (mani-skill 3.0.1 alone would write step 1's here).
        replayed_cup = group["env_states"]["actors"]["cup"][:]
        np.testing.assert_array_equal(replayed_cup[0], recorded_cup[0])
        # Later states follow the recording up to PhysX's contact warm-starting, which the
        # state dict does not hold: poses agree to millimetres (velocities only roughly).
        np.testing.assert_allclose(replayed_cup[:, :3], recorded_cup[:, :3], atol=5e-3)
        np.testing.assert_allclose(group["env_states"]["task"]["accumulators"][-1],
                                   recorded_acc[-1], rtol=1e-5, atol=1e-6)
