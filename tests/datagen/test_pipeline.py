"""End to end on CPU: one episode generated with the liquid, screened, recorded, loaded by
ManiSkill's dataset class and replayed to success; a planted jerky plan fails the screens."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace

import h5py
import numpy as np
import pytest

from fmb_tasks.datagen import pipeline
from fmb_tasks.datagen.pipeline import GenerationSettings, generate
from fmb_tasks.datagen.planner import Plan, Segment
from fmb_tasks.datagen.scene import scene_geometry
from fmb_tasks.datagen.screening import ScreenSettings, execute_plan
from fmb_tasks.datagen.timing import TimedPath

# Coarser liquid than the default keeps the test quick; the pipeline is the same.
SETTINGS = GenerationSettings(split="train", num_episodes=1, seed=0, particle_spacing=0.007)


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos")
    summary = generate(SETTINGS, out, num_workers=1, progress=False)
    yield out, summary
    if "generator" in pipeline._WORKER:
        pipeline._WORKER.pop("generator").close()
        pipeline._WORKER.clear()


def test_one_episode_is_generated_screened_and_recorded(generated) -> None:
    out, summary = generated
    assert summary["episodes"] == 1 and summary["accepted"] == 1
    assert summary["stage_counts"]["grasp_proposals"] > summary["stage_counts"]["judge_accepted"]
    assert any(k.startswith("judge: ") for k in summary["rejection_reasons"])
    meta = json.loads((out / "trajectory.json").read_text())
    assert meta["env_info"]["env_kwargs"]["control_mode"] == "pd_joint_pos"
    episode = meta["episodes"][0]
    fmb = episode["fmb"]
    assert [k["name"] for k in fmb["keyframes"]] == ["grasp", "place"]
    grasp, place = fmb["keyframes"]
    assert 0 < grasp["step"] < place["step"] < episode["elapsed_steps"]
    assert fmb["judge"] == "geometric-v1" and fmb["filtered"] is True
    assert fmb["screening"]["max_tilt_deg"] < 15 and fmb["screening"]["spill_fraction"] <= 0.01
    assert fmb["instruction"] and fmb["split"] == "train"
    # The grasp keyframe is where the TCP was when the gripper closed: beside the cup, which
    # the place keyframe has carried up onto the platform.
    assert place["tcp_pose"][2] > grasp["tcp_pose"][2]
    with h5py.File(out / "trajectory.h5") as f:
        actions = f["traj_0"]["actions"][:]
        assert "fluid" in f["traj_0"]["env_states"]
        assert bool(f["traj_0"]["success"][-1])
    assert actions.shape == (episode["elapsed_steps"], 8)
    assert np.all(actions[: grasp["step"], -1] > 0) and np.all(
        actions[grasp["step"]: place["step"], -1] < 0)
    # The log says how the episode ended; a resume skips it.
    log = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert len(log) == 1 and log[0]["accepted"]
    again = generate(SETTINGS, out, num_workers=1, progress=False)
    assert again["episodes"] == 1 and len((out / "log.jsonl").read_text().splitlines()) == 1
    with pytest.raises(ValueError, match="different settings"):
        generate(replace(SETTINGS, filter=False), out, num_workers=1, progress=False)


def test_maniskill_tools_read_the_demos(generated) -> None:
    from mani_skill.trajectory.dataset import ManiSkillTrajectoryDataset

    out, _ = generated
    meta = json.loads((out / "trajectory.json").read_text())
    dataset = ManiSkillTrajectoryDataset(str(out / "trajectory.h5"))
    assert len(dataset) == meta["episodes"][0]["elapsed_steps"]
    assert dataset[0]["action"].shape == (8,)

    result = subprocess.run(
        [sys.executable, "-m", "fmb_tasks.replay", "--traj-path", str(out / "trajectory.h5"),
         "--use-env-states", "-o", "state", "--save-traj"],
        capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr[-2000:]
    replayed = list(out.glob("trajectory.state.pd_joint_pos.*.h5"))
    assert len(replayed) == 1, result.stdout[-2000:]
    replayed_meta = json.loads(replayed[0].with_suffix(".json").read_text())
    # The replay keeps the pipeline's annotations (ManiSkill's own replay drops them).
    assert replayed_meta["episodes"][0]["fmb"] == meta["episodes"][0]["fmb"]
    with h5py.File(replayed[0]) as f:
        assert bool(f["traj_0"]["success"][-1])
        assert f["traj_0"]["obs"].shape[0] == meta["episodes"][0]["elapsed_steps"] + 1


def test_screens_reject_a_planted_jerky_transport(generated) -> None:
    generator = pipeline._WORKER["generator"]
    env = generator.env
    env.reset(seed=0, options={"config_index": 0})
    geometry = scene_geometry(env)
    rng = np.random.default_rng(0)
    start = env.unwrapped.agent.robot.get_qpos()[0].cpu().numpy().astype(np.float64)
    _, candidates = generator._propose(rng)
    verdicts = [(generator.judge.judge(c, geometry, None), c) for c in candidates]
    plan = None
    for verdict, candidate in sorted(verdicts, key=lambda vc: -vc[0].confidence):
        if verdict.accept:
            try:
                plan = generator.planner.plan(candidate, geometry, start, rng)
                break
            except Exception:  # noqa: BLE001 - the next judged grasp
                continue
    assert plan is not None
    # The same path, six times faster: 36x the acceleration of the screened plan.
    segments = []
    for segment in plan.segments:
        motion = segment.motion
        if segment.name == "transport":
            fast = np.concatenate([motion.qpos[::6], motion.qpos[-1:]])
            motion = TimedPath(dt=motion.dt, qpos=fast, ee_pos=None, peak={}, dilation=1.0)
        segments.append(Segment(segment.name, motion, segment.gripper))
    jerky = Plan(segments, plan.grasp_pose, plan.place_pose, plan.place_xy, plan.carry_peak)
    env.reset(seed=0, options={"config_index": 0})
    jerky_run = execute_plan(env, jerky, ScreenSettings(), geometry.rim_height)
    assert not jerky_run.accepted
    assert jerky_run.stage in ("tilt_screen", "fluid_screen", "task"), jerky_run.reason
    # The screened plan of this episode passed with far less tilt (first test's episode).
    out, _ = generated
    meta = json.loads((out / "trajectory.json").read_text())
    assert jerky_run.max_tilt_deg > 2 * meta["episodes"][0]["fmb"]["screening"]["max_tilt_deg"]


def test_expert_plans_depend_only_on_the_episode(generated) -> None:
    """The same episode planned before and after another one gives the same actions: nothing
    random in planning may come from an unseeded generator or from earlier episodes."""
    from policies.expert import ExpertPolicy

    env = pipeline._WORKER["generator"].env
    plans = []
    for config_index in (1, 0, 1):
        env.reset(seed=3, options={"config_index": config_index})
        expert = ExpertPolicy()
        expert.reset(env)
        assert expert.failure is None
        plans.append(expert._actions)
    np.testing.assert_array_equal(plans[0], plans[2])
    assert plans[0].shape != plans[1].shape or not np.array_equal(plans[0], plans[1])


def test_planner_goal_gives_the_plans_grasp_then_place(generated) -> None:
    """The low-level evaluation's default oracle: the expert's own grasp and place poses."""
    import torch

    from policies.common.goal import PlannerGoalProvider, make_goal_provider
    from policies.expert import plan_transport

    env = pipeline._WORKER["generator"].env
    env.reset(seed=3, options={"config_index": 0})
    base = env.unwrapped
    provider = make_goal_provider("planner")
    assert isinstance(provider, PlannerGoalProvider)
    provider.reset(env)
    assert provider.failure is None
    before = provider(None, 0, torch.tensor([False]))[0]
    after = provider(None, 0, torch.tensor([True]))[0]
    plan, _ = plan_transport(env)
    np.testing.assert_allclose(before.numpy(), plan.grasp_pose, atol=1e-6)
    np.testing.assert_allclose(after.numpy(), plan.place_pose, atol=1e-6)
    cup = base.cup.pose.p[0].numpy()
    platform = base.platform.pose.p[0].numpy()
    assert np.linalg.norm(before[:2].numpy() - cup[:2]) < 0.06
    assert np.linalg.norm(after[:2].numpy() - platform[:2]) < 0.08
    assert after[2] > before[2]
    with pytest.raises(ValueError, match="planner"):
        make_goal_provider("oracle")
