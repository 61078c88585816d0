"""FMB-CupTransport-v1 on the CPU backend: creation, determinism, evaluation, state dicts."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import sapien
import torch
from mani_skill.utils.structs.pose import Pose
from transforms3d.euler import euler2quat

import fmb_tasks  # noqa: F401
from fmb_tasks import ENV_ID, metrics
from fmb_tasks.envs.cup_transport import CupTransportEnv
from fmb_tasks.splits import CUP_FAMILIES, SPLITS, episode_config

# qpos 9 + qvel 9; tcp_pose 7, goal_pos 3, instruction_one_hot 10, is_grasped 1, cup_pose 7,
# cup_size 3, platform_size 2, tcp_to_cup_pos 3, cup_to_goal_pos 3, fill 1, spill 1.
STATE_DIM = 59


@pytest.fixture(scope="module")
def state_env():
    # The liquid has its own tests (test_env_fluid.py); these check the rigid task quickly.
    env = gym.make(ENV_ID, split="in_domain", obs_mode="state", control_mode="pd_joint_pos",
                   fluid=False)
    yield env
    env.close()


@pytest.mark.parametrize("split", SPLITS)
def test_every_split_builds_and_steps(split):
    env = gym.make(ENV_ID, split=split, obs_mode="state", fluid=False)
    obs, info = env.reset(seed=1)
    assert obs.shape[0] == 1 and torch.isfinite(obs).all()
    assert env.unwrapped.episode_configs[0].split == split
    obs, reward, *_ , info = env.step(env.action_space.sample())
    assert torch.isfinite(reward).all()
    assert info["instruction"][0] == episode_config(split, 1).instruction
    env.close()


def test_flat_state_carries_the_instruction_one_hot_not_token_ids():
    """The flat ``state`` vector: the cup family and platform colour one-hot (matching the
    instruction text), no raw token ids; dimensions as documented in docs/task.md."""
    from fmb_tasks.splits import PLATFORM_COLOURS

    env = gym.make(ENV_ID, split="in_domain", obs_mode="state", fluid=False)
    dict_env = gym.make(ENV_ID, split="in_domain", obs_mode="state_dict", fluid=False)
    try:
        for index in (0, 1, 2):
            obs, info = env.reset(seed=0, options={"config_index": index})
            dict_obs, _ = dict_env.reset(seed=0, options={"config_index": index})
            assert obs.shape == (1, STATE_DIM)
            code = dict_obs["extra"]["instruction_one_hot"][0]
            family = CUP_FAMILIES[int(code[:5].argmax())]
            colour = list(PLATFORM_COLOURS)[int(code[5:].argmax())]
            assert code.sum() == 2 and colour in info["instruction"][0]
            assert episode_config("in_domain", index).cup.family == family
            # The flat vector is the dict's leaves without the token ids.
            flat = [v.float().reshape(1, -1) for k, v in dict_obs["agent"].items()]
            flat += [v.float().reshape(1, -1) for k, v in dict_obs["extra"].items()
                     if k != "instruction_tokens"]
            torch.testing.assert_close(obs.float(), torch.cat(flat, dim=1))
    finally:
        env.close()
        dict_env.close()


@pytest.mark.parametrize("obs_mode", ["state_dict", "rgbd", "pointcloud"])
def test_observation_modes(obs_mode):
    env = gym.make(ENV_ID, split="ood_scene", obs_mode=obs_mode, fluid=False,
                   sensor_configs=dict(width=64, height=48))
    obs, _ = env.reset(seed=0)
    extra = obs["extra"]
    assert extra["instruction_tokens"].shape == (1, 16)
    assert extra["instruction_one_hot"].shape == (1, 10)
    if obs_mode == "rgbd":
        for camera in ("front_camera", "hand_camera"):
            assert obs["sensor_data"][camera]["rgb"].shape == (1, 48, 64, 3)
            assert obs["sensor_data"][camera]["depth"].shape == (1, 48, 64, 1)
        # The front camera sees the scene, not an empty frame.
        assert obs["sensor_data"]["front_camera"]["rgb"].float().std() > 5
    elif obs_mode == "pointcloud":
        assert obs["pointcloud"]["xyzw"].shape == (1, 2 * 48 * 64, 4)
    else:
        assert extra["cup_pose"].shape == (1, 7)
    env.close()


@pytest.mark.parametrize("control_mode,dim", [("pd_joint_pos", 8), ("pd_ee_delta_pose", 7),
                                              ("pd_ee_pose", 7)])
def test_control_modes(control_mode, dim):
    env = gym.make(ENV_ID, obs_mode="state", control_mode=control_mode, fluid=False)
    assert env.action_space.shape[-1] == dim
    env.close()


def test_same_seed_same_episode_and_config_index_selects(state_env):
    base = state_env.unwrapped
    state_env.reset(seed=3)
    first = (base.episode_configs[0], base.cup.pose.raw_pose.clone(),
             base.agent.robot.get_qpos().clone())
    state_env.reset(seed=9)
    state_env.reset(seed=3)
    again = (base.episode_configs[0], base.cup.pose.raw_pose.clone(),
             base.agent.robot.get_qpos().clone())
    assert first[0] == again[0]
    torch.testing.assert_close(first[1], again[1])
    torch.testing.assert_close(first[2], again[2])
    state_env.reset(seed=0, options={"config_index": 4})
    four = base.episode_configs[0]
    assert four == episode_config("in_domain", 4)
    assert four.cup_xy != first[0].cup_xy and four.instruction == base.evaluate()["instruction"][0]
    np.testing.assert_allclose(base.cup.pose.p[0, :2].numpy(), four.cup_xy, atol=1e-6)
    np.testing.assert_allclose(base.goal_pos[0].numpy(),
                               [*four.platform_center_xy, four.platform_height], atol=1e-6)


def test_bad_arguments_raise_value_errors(state_env):
    with pytest.raises(ValueError, match="valid splits"):
        gym.make(ENV_ID, split="test")
    with pytest.raises(ValueError, match="0..49"):
        state_env.reset(options={"config_index": 50})
    with pytest.raises(ValueError, match="unsupported robot"):
        gym.make(ENV_ID, robot_uids="fetch")
    with pytest.raises(ValueError, match=r"valid: \['light', 'original'\]"):
        gym.make(ENV_ID, robot_visuals="pretty")


def _place_cup(base: CupTransportEnv, xyz, tilt: float = 0.0) -> None:
    base.cup.set_pose(Pose.create_from_pq(p=torch.tensor([xyz], dtype=torch.float32),
                                          q=torch.tensor(np.array([euler2quat(tilt, 0, 0)]),
                                                         dtype=torch.float32)))


def test_evaluate_flags_for_hand_placed_cups(state_env):
    base = state_env.unwrapped
    state_env.reset(seed=0, options={"config_index": 2})
    goal = base.goal_pos[0].tolist()
    info = base.evaluate()
    assert not info["is_placed"] and info["is_upright"] and not info["success"]

    _place_cup(base, goal)  # upright on the platform's centre, robot at rest, nothing spilled
    info = base.evaluate()
    assert info["is_placed"] and info["is_upright"] and info["is_released"]
    assert info["is_robot_static"] and info["success"]
    assert info["tilt_deg"].item() == pytest.approx(0.0, abs=1e-3)

    _place_cup(base, goal, tilt=np.deg2rad(25))
    info = base.evaluate()
    assert info["tilt_deg"].item() == pytest.approx(25.0, abs=1e-3)
    assert not info["is_upright"] and not info["success"]

    _place_cup(base, [goal[0], goal[1], goal[2] + 0.05])  # hovering above the platform
    assert not base.evaluate()["is_placed"]
    half = base.platform_half_size[0].item()
    _place_cup(base, [goal[0] + half + 0.02, goal[1], goal[2]])  # beside it, at its height
    assert not base.evaluate()["is_placed"]

    _place_cup(base, goal)
    base.spill_fraction[:] = 0.06  # above the 5% tolerance
    assert not base.evaluate()["success"]
    base.spill_fraction[:] = 0.0


def test_running_metrics_match_metrics_module_and_state_round_trip(state_env):
    base = state_env.unwrapped
    state_env.reset(seed=5)
    rng = np.random.default_rng(0)
    rest = base.agent.robot.get_qpos()[0, :8].numpy().copy()
    tilts, tcps = [], []
    for step in range(30):
        action = rest + rng.normal(0, 0.05, 8) * (step % 3 == 0)
        *_, info = state_env.step(action.astype(np.float32))
        tilts.append(info["tilt_rad"].item())
        tcps.append(info["tcp_pos"][0].numpy())
    dt = base.control_dt
    assert info["orientation_error"].item() == pytest.approx(
        metrics.orientation_error(tilts, dt), rel=1e-4, abs=1e-7)
    assert info["max_tilt_deg"].item() == pytest.approx(metrics.max_tilt_angle(tilts), abs=1e-4)
    assert info["trajectory_smoothness"].item() == pytest.approx(
        metrics.trajectory_smoothness(np.array(tcps), dt), rel=1e-3)
    assert info["trajectory_smoothness"].item() > 0

    saved = base.get_state_dict()
    snapshot = base._accumulators.clone()
    for _ in range(5):
        state_env.step(rest.astype(np.float32))
    assert not torch.equal(base._accumulators, snapshot)
    base.set_state_dict(saved)
    torch.testing.assert_close(base._accumulators, snapshot)
    torch.testing.assert_close(base.get_state(), base.get_state())
    restored = base.get_state_dict()
    torch.testing.assert_close(restored["actors"]["cup"], saved["actors"]["cup"])

    # Files from before the task state existed hold only PhysX state: tolerated.
    physx_only = {k: v for k, v in saved.items() if k != "task"}
    base.set_state_dict(physx_only)
    torch.testing.assert_close(base._accumulators, snapshot)


class _CupWithProbe(CupTransportEnv):
    """The task plus a small ball, used to check that each cup's cavity is really hollow."""

    def _load_scene(self, options: dict) -> None:
        super()._load_scene(options)
        builder = self.scene.create_actor_builder()
        builder.add_sphere_collision(radius=0.008, density=1000)
        builder.add_sphere_visual(radius=0.008)
        builder.initial_pose = sapien.Pose([0, 0, 1.0])
        self.probe = builder.build(name="probe")


gym.register("FMBTest-CupProbe-v0", entry_point=_CupWithProbe, max_episode_steps=50)


def _config_index_with_family(family: str) -> int:
    return next(i for i in range(200) if episode_config("train", i).cup.family == family)


def test_a_dropped_ball_stays_inside_every_cup_family():
    env = gym.make("FMBTest-CupProbe-v0", split="train", obs_mode="state", fluid=False)
    base = env.unwrapped
    for family in CUP_FAMILIES:
        env.reset(seed=0, options={"config_index": _config_index_with_family(family)})
        asset = base.scene_builder.cup_assets[0]
        cup_p = base.cup.pose.p[0].numpy()
        # Off-centre, so the ball hits the inner floor near the wall and rolls against it.
        start = cup_p + [0.4 * asset.cavity_radii[-1], 0.0, asset.params.height + 0.03]
        base.probe.set_pose(Pose.create_from_pq(p=torch.tensor([start], dtype=torch.float32)))
        base.probe.set_linear_velocity(torch.tensor([[0.3, 0.2, -0.5]]))
        for _ in range(150):  # 1.5 s of physics
            base.scene.step()
        ball = base.probe.pose.p[0].numpy() - base.cup.pose.p[0].numpy()
        radial = np.hypot(ball[0], ball[1])
        assert radial < asset.cavity_radii.max(), family
        assert asset.cavity_floor_z - 0.002 < ball[2] < asset.params.height, family
        # Resting on the floor, not wedged halfway up a solid hull.
        assert ball[2] < asset.cavity_floor_z + 0.008 + 0.003, family
    env.close()


def test_light_imports_and_the_no_liquid_variant():
    """The registration imports neither ManiSkill nor SAPIEN; gym.make loads the task and
    wraps it as ManiSkill does; the no-liquid variant is the same task with fluid=False."""
    import subprocess
    import sys

    code = ("import sys, fmb_tasks, fmb_tasks.assets.cups, fmb_tasks.language, "
            "fmb_tasks.metrics; import gymnasium as gym; assert 'FMB-CupTransport-v1' in "
            "gym.registry; print(sorted(m for m in ('mani_skill', 'sapien', 'torch', 'taichi')"
            " if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-1500:]
    assert out.stdout.strip().splitlines()[-1] == "[]"
    from mani_skill.utils.registration import TimeLimitWrapper

    from fmb_tasks import NO_LIQUID_ENV_ID

    env = gym.make(NO_LIQUID_ENV_ID, split="in_domain", obs_mode="state")
    try:
        assert env.unwrapped.liquid is None and env.unwrapped.task_kwargs()["fluid"] is False
        limits, layer = [], env
        while hasattr(layer, "env"):
            if isinstance(layer, TimeLimitWrapper):
                limits.append(layer._max_episode_steps)
            layer = layer.env
        assert limits == [300]
        obs, _ = env.reset(seed=0, options={"config_index": 0})
        assert obs.shape == (1, STATE_DIM)
    finally:
        env.close()
    with_liquid = gym.make(ENV_ID, split="in_domain", obs_mode="state")
    try:
        assert with_liquid.unwrapped.task_kwargs()["fluid"] is True
    finally:
        with_liquid.close()


def test_a_files_env_kwargs_win_over_changed_defaults(monkeypatch):
    """Every task kwarg is recorded (task_kwargs), so an env rebuilt from an old file's
    env_kwargs runs with the file's values even after the code's defaults change."""
    env = gym.make(ENV_ID, split="in_domain", obs_mode="state", fluid=False)
    recorded = {**env.unwrapped.task_kwargs(), "obs_mode": "state"}  # what a file stores
    env.close()
    defaults = CupTransportEnv.__init__.__kwdefaults__
    monkeypatch.setitem(defaults, "robot_init_qpos_noise", 0.5)
    monkeypatch.setitem(defaults, "fluid_two_way", not recorded["fluid_two_way"])
    fresh = gym.make(ENV_ID, split="in_domain", obs_mode="state", fluid=False)
    rebuilt = gym.make(ENV_ID, **recorded)
    try:
        assert fresh.unwrapped.task_kwargs()["robot_init_qpos_noise"] == 0.5  # default moved
        assert rebuilt.unwrapped.task_kwargs() == {k: recorded[k] for k in
                                                   rebuilt.unwrapped.task_kwargs()}
    finally:
        fresh.close()
        rebuilt.close()
