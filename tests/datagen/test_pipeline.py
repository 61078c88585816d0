"""End to end on CPU: one episode generated with the liquid, screened, recorded with its RGB-D
observations, loaded by ManiSkill's dataset class and by the policies' loader, and replayed to
the same observations and spill; a planted jerky plan fails the screens."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import asdict, replace

import h5py
import numpy as np
import pytest

from fmb_tasks.datagen import pipeline
from fmb_tasks.datagen.dataset_summary import episode_motion
from fmb_tasks.datagen.grasp_planning import plan_grasps
from fmb_tasks.datagen.pipeline import GenerationSettings, generate
from fmb_tasks.datagen.planner import Plan, Segment
from fmb_tasks.datagen.scene import scene_geometry
from fmb_tasks.datagen.screening import ScreenSettings, execute_plan
from fmb_tasks.datagen.timing import TimedPath

# Coarser liquid than the default keeps the test quick; the pipeline is the same.
SETTINGS = GenerationSettings(split="train", num_episodes=1, seed=0, particle_spacing=0.007,
                              obs_mode="rgbd", camera_size=64, fluid_state_every=10)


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
    kwargs = meta["env_info"]["env_kwargs"]
    assert kwargs["control_mode"] == "pd_joint_pos"
    # Every task kwarg is recorded, defaults included, so the file rebuilds the same env.
    assert kwargs["fluid"] is True and kwargs["robot_visuals"] == "light"
    assert kwargs["fluid_sleep_after"] == 1.0 and kwargs["particle_spacing"] == 0.007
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
        assert f["traj_0"]["obs"]["sensor_data"]["front_camera"]["depth"].shape[1:] == (64, 64, 1)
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
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["split"] == "train" and manifest["counts"] == {"episodes": 1, "accepted": 1}
    assert manifest["settings"]["obs_mode"] == "rgbd" and len(manifest["runs"]) == 2
    assert "obs/sensor_data/hand_camera/rgb" in manifest["observations"]


def test_carry_settings_name_their_folder_and_old_datasets_still_resume(tmp_path) -> None:
    kinematic = replace(SETTINGS, carry_timing="kinematic", filter=False)
    assert pipeline.default_out(kinematic).name == "train-rgbd-64-kinematic-unfiltered"
    joint = replace(kinematic, carry_path="joint")
    assert pipeline.default_out(joint).name == "train-rgbd-64-kinematic-joint-unfiltered"
    assert pipeline.default_out(SETTINGS).name == "train-rgbd-64"
    fastest = replace(joint, carry_timing="panda-limits")
    assert pipeline.default_out(fastest).name == "train-rgbd-64-panda-limits-joint-unfiltered"
    with pytest.raises(ValueError, match="valid: fluid-aware, kinematic, panda-limits"):
        replace(SETTINGS, carry_timing="fast").validate()
    with pytest.raises(ValueError,
                       match="valid with it: carry timing 'kinematic' or 'panda-limits'"):
        replace(SETTINGS, carry_path="joint").validate()
    # A dataset made before the settings existed has the default carry timing and path.
    old = {k: v for k, v in json.loads(json.dumps(asdict(SETTINGS))).items()
           if k not in ("carry_timing", "carry_path")}
    (tmp_path / "manifest.json").write_text(json.dumps({"settings": old}))
    pipeline._check_settings(tmp_path, SETTINGS)
    with pytest.raises(ValueError, match=r"different settings \(carry_timing\)"):
        pipeline._check_settings(tmp_path, replace(SETTINGS, carry_timing="kinematic"))
    # One made before camera_size had its name resumes under it, and is told apart by it.
    old = json.loads(json.dumps(asdict(SETTINGS)))
    old["image_size"] = old.pop("camera_size")
    (tmp_path / "manifest.json").write_text(json.dumps({"settings": old}))
    pipeline._check_settings(tmp_path, SETTINGS)
    with pytest.raises(ValueError, match=r"different settings \(camera_size\)"):
        pipeline._check_settings(tmp_path, replace(SETTINGS, camera_size=128))
    with pytest.raises(ValueError, match="unsupported camera_size 100; valid: 64, 128, 256"):
        replace(SETTINGS, camera_size=100).validate()


def test_summary_names_the_camera_size_of_old_and_new_datasets() -> None:
    from fmb_tasks.datagen.dataset_summary import format_summary

    base = dict(folder="d", split="train", demos=1, episodes=1, demos_per_worker_hour=1.0,
                seconds_per_episode=1.0, bytes_on_disk=1, megabytes_per_demo=1.0, commits=[],
                missing_files=[], funnel=[], stage_seconds_per_episode={}, observations={})
    for settings in ({"obs_mode": "rgbd", "camera_size": 128},
                     {"obs_mode": "rgbd", "image_size": 128}):
        assert "obs rgbd 128px" in format_summary({**base, "settings": settings})


def test_maniskill_tools_read_the_demos(generated) -> None:
    from mani_skill.trajectory.dataset import ManiSkillTrajectoryDataset

    out, _ = generated
    meta = json.loads((out / "trajectory.json").read_text())
    steps = meta["episodes"][0]["elapsed_steps"]
    dataset = ManiSkillTrajectoryDataset(str(out / "trajectory.h5"), load_count=-1)
    assert len(dataset) == steps
    item = dataset[0]
    assert item["action"].shape == (8,)
    assert item["obs"]["sensor_data"]["hand_camera"]["rgb"].shape == (64, 64, 3)
    assert meta["env_info"]["env_kwargs"]["obs_mode"] == "rgbd"


def test_policy_loader_reads_the_recorded_observations(generated) -> None:
    from policies.data.dataset import load_episodes

    out, _ = generated
    (episode,) = load_episodes(out, cameras=("front_camera", "hand_camera"), input_size=64)
    meta = json.loads((out / "trajectory.json").read_text())
    steps = meta["episodes"][0]["elapsed_steps"]
    assert episode.length == steps
    assert episode.images["front_camera"].shape[0] == steps + 1
    assert episode.images["front_camera"].shape[-2:] == (64, 64)


def test_demos_are_small_and_store_the_liquid_every_few_steps(generated) -> None:
    out, _ = generated
    with h5py.File(out / "trajectory.h5") as f:
        stored = f["traj_0"]["env_states"]["fluid"]["stored"][:, 0]
        steps = len(f["traj_0"]["actions"])
    expected = np.zeros(steps + 1, bool)
    expected[::SETTINGS.fluid_state_every] = True
    expected[-1] = True
    np.testing.assert_array_equal(stored.astype(bool), expected)
    size = (out / "episodes" / "ep_00000.h5").stat().st_size
    assert size < 4e6, size


def test_replay_from_env_states_reproduces_observations_and_spill(generated) -> None:
    """``fmb_tasks.replay --use-env-states -o rgbd`` steps the recorded actions from each
    recorded state: its pictures match the ones rendered at generation, and the liquid, stored
    every 10 steps only, runs on between them to the recorded spill."""
    out, _ = generated
    meta = json.loads((out / "trajectory.json").read_text())
    result = subprocess.run(
        [sys.executable, "-m", "fmb_tasks.replay", "--traj-path", str(out / "trajectory.h5"),
         "--use-env-states", "-o", "rgbd", "--save-traj"],
        capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr[-2000:]
    replayed = list(out.glob("trajectory.rgbd.pd_joint_pos.*.h5"))
    assert len(replayed) == 1, result.stdout[-2000:]
    replayed_meta = json.loads(replayed[0].with_suffix(".json").read_text())
    # The replay keeps the pipeline's annotations (ManiSkill's own replay drops them).
    assert replayed_meta["episodes"][0]["fmb"] == meta["episodes"][0]["fmb"]
    with h5py.File(replayed[0]) as new, h5py.File(out / "trajectory.h5") as old:
        assert bool(new["traj_0"]["success"][-1])
        # The replay's observation t comes from stepping PhysX from recorded state t - 1, which
        # restores poses and velocities but not contact caches: once the fingers touch the cup
        # the joints differ by up to ~3e-4 rad, and pixels on edges can flip.
        for cam in ("front_camera", "hand_camera"):
            ours, theirs = (f["traj_0"]["obs"]["sensor_data"][cam] for f in (old, new))
            depth_ours, depth_theirs = ours["depth"][:], theirs["depth"][:]
            assert (depth_ours != depth_theirs).mean() <= DEPTH_PIXELS_TOLERANCE, cam
            difference = np.abs(ours["rgb"][:].astype(float) - theirs["rgb"][:])
            assert difference.mean() <= RGB_REPLAY_TOLERANCE, (cam, difference.mean())
        spill = (f["traj_0"]["env_states"]["task"]["spill_fraction"][:, 0] for f in (old, new))
        np.testing.assert_allclose(*spill, atol=SPILL_REPLAY_TOLERANCE)


def test_replay_through_ray_writes_what_the_local_pool_writes(generated, tmp_path) -> None:
    """``fmb_tasks.replay --backend ray --num-envs 2``: the two worker shares run as Ray jobs
    (a real Ray instance on the loopback address) and give the same merged file as ManiSkill's
    local pool of 2 processes.  State observations: what is checked is the backend's share
    and merge; rendering the replay is ``test_replay_from_env_states_...``'s job."""
    ray = pytest.importorskip("ray")
    from mani_skill.trajectory.merge_trajectory import merge_trajectories

    from fmb_tasks import replay

    out, _ = generated
    sources = {}
    for backend in ("local", "ray"):
        folder = tmp_path / backend
        folder.mkdir()
        merge_trajectories(str(folder / "two.h5"), [str(out / "trajectory.h5")] * 2)
        sources[backend] = folder / "two.h5"
    flags = ["--use-env-states", "-o", "state", "--save-traj", "--num-envs", "2"]
    local = subprocess.run([sys.executable, "-m", "fmb_tasks.replay", "--traj-path",
                            str(sources["local"]), *flags],
                           capture_output=True, text=True, timeout=900)
    assert local.returncode == 0, local.stderr[-2000:]
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             _node_ip_address="127.0.0.1")
    try:
        replay.main(["--traj-path", str(sources["ray"]), *flags, "--backend", "ray"])
    finally:
        ray.shutdown()
    files = {b: list(sources[b].parent.glob("two.state.pd_joint_pos.*.h5")) for b in sources}
    assert [len(f) for f in files.values()] == [1, 1], files
    metas = [json.loads(f[0].with_suffix(".json").read_text())["episodes"] for f in files.values()]
    assert len(metas[0]) == 2 and metas[0] == metas[1]
    with h5py.File(files["local"][0]) as a, h5py.File(files["ray"][0]) as b:
        for traj in ("traj_0", "traj_1"):
            assert a[traj]["obs"].shape[0] == metas[0][0]["elapsed_steps"] + 1
            for key in ("obs", "actions"):
                np.testing.assert_array_equal(a[traj][key][:], b[traj][key][:])
            np.testing.assert_array_equal(a[traj]["env_states"]["fluid"]["positions"][:],
                                          b[traj]["env_states"]["fluid"]["positions"][:])
    with pytest.raises(ValueError, match="--num-envs 2 or more"):
        replay.main(["--traj-path", str(sources["ray"]), "-o", "rgbd", "--backend", "ray"])
    with pytest.raises(ValueError, match=r"valid: \['local', 'ray'\]"):
        replay.main(["--traj-path", str(sources["ray"]), "--backend", "slurm"])


# Measured on the test's episode: 0.05% (front) and 1.0% (wrist) of depth pixels differ, nearly
# all after the grasp; RGB differs by 0.002 and 0.047 grey levels on average; the replayed
# spill equals the recorded one at every step. The bounds leave a few times that.
DEPTH_PIXELS_TOLERANCE = 0.03  # fraction of all depth pixels of the episode
RGB_REPLAY_TOLERANCE = 0.25  # grey levels, mean over all pixels
SPILL_REPLAY_TOLERANCE = 0.005  # fraction of the liquid


def test_screens_reject_a_planted_jerky_transport(generated) -> None:
    generator = pipeline._WORKER["generator"]
    env = generator.env
    env.reset(seed=0, options={"config_index": 0})
    geometry = scene_geometry(env)
    found = plan_grasps(env, geometry, generator.planner, generator.judge,
                        np.random.default_rng(0), grasps_to_plan=1)
    assert found.plans, found.reason
    plan = found.plans[0][0]
    # The same path, six times faster: 36x the acceleration of the screened plan.
    segments = []
    for segment in plan.segments:
        motion = segment.motion
        if segment.name == "transport":
            fast = np.concatenate([motion.qpos[::6], motion.qpos[-1:]])
            motion = TimedPath(dt=motion.dt, qpos=fast, ee_pos=None, peak={}, dilation=1.0)
        segments.append(Segment(segment.name, motion, segment.gripper))
    jerky = Plan(segments, plan.grasp_pose, plan.place_pose, plan.place_xy, plan.carry_peak)
    jerky_run, _ = execute_plan(env, jerky, ScreenSettings(), geometry.rim_height,
                                dict(seed=0, options={"config_index": 0}))
    assert not jerky_run.accepted
    assert jerky_run.stage in ("tilt_screen", "fluid_screen", "task"), jerky_run.reason
    # It fails for what the screens measure: spill, slosh or tilt beyond their limits.
    assert (jerky_run.spill_fraction > 0.01 or jerky_run.slosh_ratio > 0.6
            or jerky_run.max_tilt_deg > 15), jerky_run.summary()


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


def test_expert_takes_the_pipelines_carry_settings(generated) -> None:
    """``carry_timing="kinematic"`` gives the expert the liquid-unaware planner's transport,
    the one the unfiltered demos use: a faster carry than the fluid-aware one of the same
    episode; "panda-limits" (the arm's full limits) accelerates harder still.  A bad setting
    fails when the policy is made, naming the valid ones."""
    from policies.expert import ExpertPolicy, plan_transport
    from policies.registry import make_policy

    env = pipeline._WORKER["generator"].env
    steps, peak = {}, {}
    for timing in ("fluid-aware", "kinematic", "panda-limits"):
        env.reset(seed=3, options={"config_index": 0})
        expert = ExpertPolicy(carry_timing=timing)
        expert.reset(env)
        assert expert.failure is None
        plan, _ = plan_transport(env, expert.grasps_to_plan, timing)
        np.testing.assert_array_equal(plan.actions(), expert._actions)
        steps[timing] = plan.num_steps
        peak[timing] = plan.carry_peak["joint_acceleration"]
    assert steps["kinematic"] < steps["fluid-aware"], steps
    assert peak["panda-limits"] > peak["kinematic"] > peak["fluid-aware"], peak
    with pytest.raises(ValueError, match="valid: fluid-aware, kinematic, panda-limits"):
        make_policy("expert", carry_timing="fast")


def test_joint_space_carry_tilts_the_hand_where_the_cartesian_one_keeps_it(generated) -> None:
    """``carry_path="joint"`` (the cuRobo-like planner of the w/o Traj. Filter ablation) joins
    the same grasp and place by a straight line in joint space: the hand, upright and fixed
    along the Cartesian carry, turns on the way, and the plan is still timed and executable."""
    from transforms3d.quaternions import qinverse, qmult, quat2axangle

    from fmb_tasks.datagen.grasp_planning import plan_grasps
    from fmb_tasks.datagen.judges import GeometricJudge
    from fmb_tasks.datagen.planner import TransportPlanner, planner_settings

    env = pipeline._WORKER["generator"].env
    turns = {}
    for path in ("cartesian", "joint"):
        env.reset(seed=3, options={"config_index": 0})
        planner = TransportPlanner(env, planner_settings("kinematic", path))
        found = plan_grasps(env, scene_geometry(env), planner, GeometricJudge(),
                            np.random.default_rng(3), grasps_to_plan=1)
        assert found.plans, found.rejections
        plan = found.plans[0][0]
        carry = plan.segments[[s.name for s in plan.segments].index("transport")].motion
        start = planner.tcp_pose(np.concatenate([carry.qpos[0], [0.04, 0.04]]))
        angles = []
        for q in carry.qpos:
            pose = planner.tcp_pose(np.concatenate([q, [0.04, 0.04]]))
            angles.append(abs(quat2axangle(qmult(qinverse(start[3:]), pose[3:]))[1]))
        end = planner.tcp_pose(np.concatenate([carry.qpos[-1], [0.04, 0.04]]))
        np.testing.assert_allclose(end[:3], plan.place_pose[:3], atol=3e-3)
        turns[path] = np.degrees(max(min(a, 2 * np.pi - a) for a in angles))
    # The Cartesian carry may turn only about the vertical (the planned yaw) and by design
    # not at all at yaw 0; the joint line drifts off the fixed orientation.
    assert turns["joint"] > turns["cartesian"] + 0.5, turns
    with pytest.raises(ValueError, match="valid with it: carry timing 'kinematic'"):
        planner_settings("fluid-aware", "joint")
    with pytest.raises(ValueError, match="valid: cartesian, joint"):
        planner_settings("kinematic", "curved")


def test_planner_goal_gives_the_plans_grasp_then_place(generated) -> None:
    """The low-level evaluation's default oracle: the expert's own grasp and place poses."""
    import torch

    from policies.expert import plan_transport
    from policies.goal import PlannerGoalProvider, make_goal_provider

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


def test_dataset_info_summarises_the_folder(generated) -> None:
    out, _ = generated
    result = subprocess.run([sys.executable, "scripts/dataset_info.py", str(out), "--json"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    info = json.loads(result.stdout)  # JSON alone on stdout
    assert info["demos"] == 1 and info["episodes"] == 1 and not info["missing_files"]
    assert info["funnel"][-1] == {"stage": "accepted demos", "into": 1, "out": 1}
    assert info["observations"]["obs/sensor_data/front_camera/rgb"][0][1:] == [64, 64, 3]
    assert 0 < info["megabytes_per_demo"] < 4
    motion = info["motion"]  # the demo's screening record and its carry's kinematics
    assert motion["demos"] == 1 and motion["fail_screens"] == [] and motion["fail_task"] == []
    assert 0 < motion["stats"]["peak_accel"]["max"] < 10
    assert motion["stats"]["peak_horizontal_accel"]["max"] <= motion["stats"]["peak_accel"]["max"]


def test_episode_motion_measures_a_known_carry(tmp_path) -> None:
    dt = 0.05
    t = np.arange(40) * dt
    cup = np.zeros((40, 13))
    cup[:, 0] = 0.5 * 1.5 * t**2  # 1.5 m/s^2 sideways from step 10 to 30, then 0.1 m/s^3 up
    cup[:, 2] = 0.1 / 6 * t**3
    with h5py.File(tmp_path / "ep_00000.h5", "w") as f:
        f.create_dataset("traj_0/env_states/actors/cup", data=cup)
    screening = dict(success=False, max_tilt_deg=3.0, spill_fraction=0.02, slosh_ratio=0.2)
    meta = {"episodes": [{"fmb": {"screening": screening,
                                  "plan": {"segments": {"transport": 10, "release": 30}}}}]}
    (tmp_path / "ep_00000.json").write_text(json.dumps(meta))
    row = episode_motion(tmp_path / "ep_00000.h5", dt)
    # The carry's last state is step 30: t = 1.45 s there, a_z = 0.1 t.
    assert row["peak_horizontal_accel"] == pytest.approx(1.5, rel=1e-3)
    assert row["peak_accel"] == pytest.approx(np.hypot(1.5, 0.1 * 1.45), rel=2e-3)
    assert row["peak_jerk"] == pytest.approx(0.1, rel=2e-2)
    assert not row["passes_screens"] and not row["success"]  # 2% spilled: over the 1% screen


def test_baseline_conversion_path_replays_to_success(generated) -> None:
    """The path docs/baselines.md gives ManiSkill's stock baselines: convert a generated demo
    to state observations and end-effector delta actions with ``fmb_tasks.replay``, read it
    with ``ManiSkillTrajectoryDataset``, rebuild the env from the file's ``env_kwargs`` and
    step the converted actions in a ``ManiSkillVectorEnv`` to success."""
    import gymnasium as gym
    import torch
    from mani_skill.trajectory.dataset import ManiSkillTrajectoryDataset
    from mani_skill.vector.wrappers.gymnasium import ManiSkillVectorEnv

    out, _ = generated
    result = subprocess.run(
        [sys.executable, "-m", "fmb_tasks.replay", "--traj-path", str(out / "trajectory.h5"),
         "--use-first-env-state", "-o", "state", "-c", "pd_ee_delta_pose", "--save-traj"],
        capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr[-2000:]
    (converted,) = out.glob("trajectory.state.pd_ee_delta_pose.*.h5")
    meta = json.loads(converted.with_suffix(".json").read_text())
    episode = meta["episodes"][0]
    assert episode["success"]
    dataset = ManiSkillTrajectoryDataset(str(converted), load_count=-1)
    assert len(dataset) == episode["elapsed_steps"]
    assert dataset[0]["obs"].shape == (59,) and dataset[0]["action"].shape == (7,)
    env_kwargs = meta["env_info"]["env_kwargs"]
    assert env_kwargs["control_mode"] == "pd_ee_delta_pose" and "fluid" in env_kwargs
    env = ManiSkillVectorEnv(gym.make(meta["env_info"]["env_id"], **env_kwargs),
                             ignore_terminations=True, record_metrics=True)
    try:
        obs, _ = env.reset(**episode["reset_kwargs"])
        torch.testing.assert_close(obs[0].float(), torch.as_tensor(dataset[0]["obs"]).float(),
                                   atol=1e-4, rtol=0)
        with h5py.File(converted) as f:
            actions = torch.as_tensor(f["traj_0"]["actions"][:])
        for action in actions:
            obs, reward, terminated, truncated, info = env.step(action[None])
        assert bool(info["success"][0]) and float(info["spill_fraction"][0]) < 0.01
    finally:
        env.close()
