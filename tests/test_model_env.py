"""Self-describing models (their env block) and the settled-trial rule of the evaluation."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from fmb_tasks.episode import EpisodeRun
from fmb_tasks.evaluation import JERK_WARMUP_STEPS, Settle
from policies.model_env import env_from_demos, model_env, resolve_env

SHIPPED = "models/fmb_hierarchy"


def _model(tmp_path: Path, env: dict, name: str = "model") -> str:
    folder = tmp_path / name
    folder.mkdir()
    (folder / "config.json").write_text(json.dumps({"policy_type": "hierarchical",
                                                    "env": env}))
    return str(folder)


def test_the_shipped_model_describes_its_env_and_still_loads() -> None:
    from policies.registry import make_policy

    env = model_env(SHIPPED)
    assert env == {"obs_mode": "rgbd", "camera_size": 64, "control_mode": "pd_ee_pose",
                   "liquid_scheme": "pbf"}
    assert make_policy(SHIPPED).control_mode == env["control_mode"]


def test_flags_left_out_take_the_models_values_and_registered_names_have_none(tmp_path):
    model = _model(tmp_path, {"obs_mode": "rgbd", "camera_size": 64, "liquid_scheme": "pbf"})
    env = resolve_env(model, obs_mode=None, camera_size=None, liquid_scheme=None)
    assert env == {"obs_mode": "rgbd", "camera_size": 64, "control_mode": None,
                   "liquid_scheme": "pbf"}
    assert resolve_env(model, camera_size=64)["camera_size"] == 64  # agreeing is fine
    assert resolve_env("expert", obs_mode="state")["obs_mode"] == "state"
    assert resolve_env("expert")["liquid_scheme"] is None


def test_a_flag_that_contradicts_the_model_names_both_values(tmp_path):
    model = _model(tmp_path, {"obs_mode": "rgbd", "camera_size": 64, "liquid_scheme": "pbf"})
    with pytest.raises(ValueError, match=r"--camera-size 128 contradicts .*camera_size=64"):
        resolve_env(model, camera_size=128)
    with pytest.raises(ValueError, match=r"--obs-mode 'state' contradicts .*'rgbd'"):
        resolve_env(model, obs_mode="state")
    with pytest.raises(ValueError, match="allow-other-liquid"):
        resolve_env(model, liquid_scheme="wcsph")
    env = resolve_env(model, liquid_scheme="wcsph", allow_other_liquid=True)
    assert env["liquid_scheme"] == "wcsph"


def test_a_bad_env_block_is_one_line(tmp_path):
    with pytest.raises(ValueError, match="unknown model env keys"):
        model_env(_model(tmp_path, {"camera": 64}))
    with pytest.raises(ValueError, match=r"camera_size must be an int >= 16 px or null, got 4"):
        model_env(_model(tmp_path, {"camera_size": 4}, name="small"))
    # A model exported before camera_size had its name: the old key, the same checks.
    with pytest.raises(ValueError, match=r"camera_size must be an int >= 16 px or null, got 4"):
        model_env(_model(tmp_path, {"image_size": 4}, name="old_small"))


def test_a_model_exported_with_the_old_image_size_key_still_loads(tmp_path):
    model = _model(tmp_path, {"obs_mode": "rgbd", "image_size": 64, "liquid_scheme": "pbf"})
    assert model_env(model) == {"obs_mode": "rgbd", "camera_size": 64, "liquid_scheme": "pbf"}
    with pytest.raises(ValueError, match=r"--camera-size 128 contradicts .*camera_size=64"):
        resolve_env(model, camera_size=128)


def test_env_from_demos_reads_the_recorded_env_kwargs(tmp_path):
    episodes = tmp_path / "episodes"
    episodes.mkdir()
    info = {"env_info": {"env_id": "FMB-CupTransport-v1", "env_kwargs": {
        "obs_mode": "rgbd", "liquid_scheme": "wcsph", "control_mode": "pd_joint_pos",
        "sensor_configs": {"width": 48, "height": 48}}}}
    (episodes / "ep_00000.json").write_text(json.dumps(info))
    assert env_from_demos(tmp_path) == {"obs_mode": "rgbd", "camera_size": 48,
                                        "liquid_scheme": "wcsph"}
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ValueError, match="no ManiSkill trajectory"):
        env_from_demos(empty)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        env_from_demos(tmp_path / "missing")


def test_eval_cli_rejects_a_contradicting_flag_before_any_env_starts() -> None:
    out = subprocess.run([sys.executable, "scripts/eval.py", "--policy", SHIPPED,
                          "--camera-size", "128", "--num-configs", "1"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode != 0 and "Traceback" not in out.stderr, out.stderr[-2000:]
    last = out.stderr.strip().splitlines()[-1]
    assert "contradicts" in last and "128" in last and "camera_size=64" in last, last
    assert "eval " not in out.stderr  # no progress bar started


def _info(success: bool, spill: float = 0.0, tilt: float = 0.01) -> dict:
    return {"success": [success], "spill_fraction": [spill], "tilt_rad": [tilt]}


def test_settle_ends_on_held_success_and_on_spill_only() -> None:
    settle = Settle(hold=3, max_steps=300, spill_tolerance=0.05)
    calls = [_info(True), _info(True), _info(False), _info(True), _info(True)]
    assert [settle(i, None, None, None, None, None, x) for i, x in enumerate(calls)] == \
        [None] * 5  # the streak restarts after a lost success
    assert settle(5, None, None, None, None, None, _info(True)) == "success held"
    spill = Settle(hold=3, max_steps=300, spill_tolerance=0.05)
    assert spill(0, None, None, None, None, None, _info(False, spill=0.049)) is None
    assert spill(1, None, None, None, None, None, _info(True, spill=0.05)) == "spilled"


def test_settle_carries_the_metrics_to_max_steps_as_standing_still() -> None:
    settle = Settle(hold=20, max_steps=300, spill_tolerance=0.05)
    run = EpisodeRun(steps=200, success=True, ever_grasped=True, placed=True,
                     spill_fraction=0.0, orientation_error=0.5, max_tilt_deg=3.0,
                     trajectory_smoothness=40.0, stopped="success held",
                     info=_info(True, tilt=0.02))
    carried = settle.extrapolate(run, control_dt=0.05)
    assert carried["orientation_error"] == pytest.approx(0.5 + 0.02 * 100 * 0.05)
    jerk_samples = (200 - JERK_WARMUP_STEPS) / (300 - JERK_WARMUP_STEPS)
    assert carried["trajectory_smoothness"] == pytest.approx(40.0 * jerk_samples)
    spilled = EpisodeRun(**{**run.__dict__, "stopped": "spilled", "success": False})
    assert settle.extrapolate(spilled, control_dt=0.05) == {}  # a failure keeps its metrics
