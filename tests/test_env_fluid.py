"""The Taichi liquid inside FMB-CupTransport-v1: spill, state dicts, rendering, cup swaps."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from mani_skill.utils.structs.pose import Pose
from transforms3d.euler import euler2quat

import fluid
import fmb_tasks  # noqa: F401
from fmb_tasks.envs.liquid import GRAVITY, CupLiquid
from fmb_tasks.splits import episode_config


@pytest.fixture(scope="module")
def liquid_env():
    # A coarse spacing keeps the particle count (and the test time) small.
    env = gym.make("FMB-CupTransport-v1", split="in_domain", obs_mode="state",
                   control_mode="pd_joint_pos", render_mode="rgb_array", particle_spacing=0.006)
    yield env
    env.close()


def _hold(env, steps: int) -> dict:
    qpos = env.unwrapped.agent.robot.get_qpos()[0, :8].numpy().astype(np.float32)
    for _ in range(steps):
        *_, info = env.step(qpos)
    return info


def _blue_pixels(image: np.ndarray) -> int:
    rgb = image.astype(int)
    return int(((rgb[..., 2] > 180) & (rgb[..., 0] < 110) & (rgb[..., 1] > 100)
                & (rgb[..., 1] < 180)).sum())


def test_liquid_at_rest_stays_in_the_cup_and_its_mass_is_carried(liquid_env):
    base = liquid_env.unwrapped
    liquid_env.reset(seed=0, options={"config_index": 1})
    sim = base.liquid.sim
    assert sim.num_active()[0] > 100
    info = _hold(liquid_env, 10)
    assert info["spill_fraction"].item() == 0.0
    points = sim.positions()[0]
    points = points[~np.isnan(points[:, 0])]
    cup = base.cup.pose.p[0].numpy()
    asset = base.scene_builder.cup_assets[0]
    radial = np.hypot(points[:, 0] - cup[0], points[:, 1] - cup[1])
    assert radial.max() < asset.cavity_radii.max()
    assert points[:, 2].min() > cup[2] + asset.cavity_floor_z - 1e-3
    # The cup body is heavier than its wall alone by the liquid's mass (within 10%: the
    # analytic fill volume vs. a particle lattice at 7 mm spacing).
    wall_mass = asset.empty_mass(1200.0)
    carried = base.scene_builder.cup_masses[0] - wall_mass
    assert carried == pytest.approx(sim.liquid_mass()[0], rel=0.1)


def test_the_liquid_checks_step_as_the_env_does(liquid_env):
    """``fluid.validation`` and the liquid benchmarks step with HOST_DT: the substeps they
    measure are the env's only while that is its physics step."""
    from fluid import validation

    assert liquid_env.unwrapped.sim_freq * validation.HOST_DT == pytest.approx(1.0)


def test_tipping_the_cup_spills_and_fails_the_episode(liquid_env):
    base = liquid_env.unwrapped
    liquid_env.reset(seed=0, options={"config_index": 1})
    clean = liquid_env.render()[0].numpy()
    goal = base.goal_pos[0].tolist()
    cup_p = base.cup.pose.p[0].tolist()
    base.cup.set_pose(Pose.create_from_pq(
        p=torch.tensor([[cup_p[0], cup_p[1], 0.06]]),
        q=torch.tensor(np.array([euler2quat(np.deg2rad(110), 0, 0)]), dtype=torch.float32)))
    info = _hold(liquid_env, 25)
    assert info["spill_fraction"].item() > 0.5
    # Spilled liquid is drawn in the video frames.
    assert _blue_pixels(liquid_env.render()[0].numpy()) > _blue_pixels(clean) + 200
    # Even a perfectly placed cup fails once the liquid is on the table.
    base.cup.set_pose(Pose.create_from_pq(p=torch.tensor([goal])))
    base.cup.set_linear_velocity(torch.zeros((1, 3)))
    info = base.evaluate()
    assert info["is_placed"] and not info["success"]


def test_fluid_state_round_trips_through_the_env_state_dict(liquid_env):
    base = liquid_env.unwrapped
    liquid_env.reset(seed=0, options={"config_index": 1})
    _hold(liquid_env, 3)
    saved = base.get_state_dict()
    assert saved["fluid"]["positions"].shape[0] == 1
    before = base.liquid.positions().copy()
    base.cup.set_pose(Pose.create_from_pq(
        p=base.cup.pose.p.clone(),
        q=torch.tensor(np.array([euler2quat(np.deg2rad(120), 0, 0)]), dtype=torch.float32)))
    _hold(liquid_env, 10)
    assert base.evaluate()["spill_fraction"].item() > 0.2
    spilled_state = base.get_state_dict()
    spilled = base.evaluate()["spill_fraction"].item()
    base.set_state_dict(saved)
    np.testing.assert_allclose(base.liquid.positions(), before, atol=1e-6)
    assert base.liquid.spilled_fraction()[0] == 0.0
    assert base.spill_fraction[0].item() == 0.0
    # What a replay with --use-env-states does: the recorded spill comes back exactly.
    base.set_state_dict(spilled_state)
    assert base.evaluate()["spill_fraction"].item() == spilled
    assert base.liquid.spilled_fraction()[0] == pytest.approx(spilled, abs=1e-6)

    # ManiSkill's replay hands back one env's state as unbatched numpy arrays read from .h5.
    def unbatch(tree):
        return {k: unbatch(v) if isinstance(v, dict) else np.asarray(v)[0]
                for k, v in tree.items()}

    base.set_state_dict(saved)
    base.set_state_dict(unbatch(spilled_state))
    assert base.liquid.spilled_fraction()[0] == pytest.approx(spilled, abs=1e-6)


def test_a_new_cup_reuses_the_solver_with_its_own_cavity(liquid_env):
    base = liquid_env.unwrapped
    liquid_env.reset(seed=0, options={"config_index": 1})
    solver = base.liquid.sim
    first_cup = base.episode_configs[0].cup
    other = next(i for i in range(2, 50)
                 if episode_config("in_domain", i).cup.family != first_cup.family)
    liquid_env.reset(seed=0, options={"config_index": other})
    assert base.liquid.sim is solver  # swapped with set_cavities, not rebuilt (no recompile)
    asset = base.scene_builder.cup_assets[0]
    fill = base.episode_configs[0].fill_fraction * float(asset.cavity_heights[-1])
    cavity = fluid.CupCavity.from_profile(asset.cavity_radii, asset.cavity_heights,
                                          wall_thickness=asset.params.wall_thickness)
    assert solver.num_active()[0] == len(cavity.lattice_fill(fill, base.particle_spacing))
    info = _hold(liquid_env, 5)
    assert info["spill_fraction"].item() == 0.0
    points = solver.positions()[0]
    points = points[~np.isnan(points[:, 0])]
    cup = base.cup.pose.p[0].numpy()
    assert np.hypot(points[:, 0] - cup[0], points[:, 1] - cup[1]).max() < asset.cavity_radii.max()


def test_spill_tolerance_configs_are_fillable():
    # Every fill level a split can draw fits under its cup's rim at the default spacing.
    for split in ("train", "ood_object"):
        for index in range(20):
            config = episode_config(split, index)
            assert 0.5 <= config.fill_fraction <= 0.7


def test_sloshing_force_is_small_at_rest_and_appears_when_the_cup_is_jolted(liquid_env):
    base = liquid_env.unwrapped
    liquid_env.reset(seed=0, options={"config_index": 1})
    assert base.fluid_two_way
    _hold(liquid_env, 10)
    weight = base.liquid.sim.liquid_mass()[0] * 9.81
    # At rest the rigid model (the cup carries the liquid's mass) explains the liquid's force:
    # the residual is a few percent of its weight (particle pressure noise).
    assert np.linalg.norm(base.liquid._slosh[0]) < 0.1 * weight
    base.cup.set_linear_velocity(torch.tensor([[0.6, 0.0, 0.0]]))
    _hold(liquid_env, 1)
    assert np.linalg.norm(base.liquid._slosh[0]) > 0.1 * weight
    # The filtered force is part of the env's state: a reload applies the same force.
    state = base.get_state_dict()
    jolted = base.liquid._slosh.copy()
    _hold(liquid_env, 5)
    assert not np.allclose(base.liquid._slosh, jolted)
    base.set_state_dict(state)
    np.testing.assert_allclose(base.liquid._slosh, jolted)


def test_no_sloshing_force_before_the_liquid_has_been_stepped(liquid_env):
    """Right after a reset the solver reports no force yet; taking that zero for the liquid's
    force would leave the rigid weight alone and push the cup up by a quarter of it."""
    base = liquid_env.unwrapped
    liquid_env.reset(seed=0, options={"config_index": 1})
    liquid = base.liquid
    pose = base.cup.pose.raw_pose.numpy().astype(np.float64)
    liquid.reset(pose, [0], np.array([base.scene_builder.fill_heights[0]]))
    base.set_state_dict(base.get_state_dict())  # a replay's first state is saved here
    force, torque = liquid.sloshing_wrench(pose, pose[:, :3], 0.01)
    assert not force.any() and not torque.any(), (force, torque)
    liquid.step(pose, 0.01)
    force, _ = liquid.sloshing_wrench(pose, pose[:, :3], 0.01)
    assert force.any()


def test_rigid_reference_follows_the_poses_the_liquid_was_stepped_with(liquid_env):
    """The rigid model's acceleration is differentiated from the cup poses the liquid saw, not
    from PhysX's velocity (which for a grasped body includes the contact solver's bias): under
    a steady push the liquid's force on the cup and -m (a - g) from those poses agree."""
    base = liquid_env.unwrapped
    liquid_env.reset(seed=0, options={"config_index": 1})
    liquid = base.liquid
    start = base.cup.pose.raw_pose.numpy().astype(np.float64)
    liquid.reset(start, [0], np.array([base.scene_builder.fill_heights[0]]))
    dt, accel = 0.01, np.array([1.5, -1.0, 0.5])
    forces, references = [], []
    for step in range(1, 41):
        pose = start.copy()
        pose[0, :3] += 0.5 * accel * (step * dt) ** 2
        liquid.step(pose, dt)
        np.testing.assert_allclose(liquid.rigid_acceleration(dt)[0],
                                   accel if step >= 2 else 0.5 * accel * step, atol=1e-6)
        if step >= 20:
            forces.append(liquid.sim.cup_wrench()[0, :3])
            references.append(-liquid.rigid_liquid_mass[0] * (accel - GRAVITY))
    residual = np.linalg.norm(np.mean(forces, axis=0) - np.mean(references, axis=0))
    assert residual < 0.1 * np.linalg.norm(references[0]), (np.mean(forces, axis=0), references[0])
    # A loaded state carries the pose history: the push is seen at once. One saved without
    # it (older trajectory files) gives no acceleration until two new poses arrive.
    saved = liquid.state_dict()
    liquid.load_state_dict(saved)
    pose = start.copy()
    pose[0, :3] += 0.5 * accel * (41 * dt) ** 2
    liquid.step(pose, dt)
    np.testing.assert_allclose(liquid.rigid_acceleration(dt)[0], accel, atol=1e-6)
    liquid.load_state_dict({k: v for k, v in saved.items()
                            if k not in CupLiquid.COUPLING_STATE_KEYS})
    for step in range(41, 44):
        pose = start.copy()
        pose[0, :3] += 0.5 * accel * (step * dt) ** 2
        liquid.step(pose, dt)
        np.testing.assert_allclose(liquid.rigid_acceleration(dt)[0],
                                   accel if step == 43 else 0.0, atol=1e-6)
    # A liquid force that is not finite is refused before it reaches PhysX.
    real = liquid.sim.cup_wrench
    liquid.sim.cup_wrench = lambda: np.full((1, 6), np.nan)
    try:
        with pytest.raises(FloatingPointError, match=r"not finite \(envs \[0\]\)"):
            liquid.sloshing_wrench(pose, pose[:, :3], dt)
    finally:
        liquid.sim.cup_wrench = real


def test_sloshing_torque_of_a_tilted_cup_at_rest_tips_it_further(liquid_env):
    """Held still at 20 degrees, the liquid's centre lies downhill of the rigid cylinder that
    the cup body carries: the sloshing torque is (l_liquid - l_rigid) x m g, about the tilt
    axis and in its sense, and the shift matches R^2 sin(theta) / (4 H) for a near-cylinder."""
    import sapien

    base = liquid_env.unwrapped
    liquid_env.reset(seed=0, options={"config_index": 0})
    asset = base.scene_builder.cup_assets[0]
    assert asset.params.family == "can"
    fill = base.scene_builder.fill_heights[0]
    theta = np.deg2rad(20.0)
    pose = base.cup.pose.raw_pose.numpy().astype(np.float64).copy()
    pose[0, 3:] = [np.cos(theta / 2), np.sin(theta / 2), 0.0, 0.0]  # about +x
    body = base.cup._objs[0].find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
    com = np.array((sapien.Pose(pose[0, :3], pose[0, 3:]) * body.cmass_local_pose).p)[None]
    liquid = base.liquid
    liquid.reset(pose, [0], np.array([fill]))
    torques, shifts = [], []
    rigid_com = pose[0, :3] + fluid.quat_to_matrix(pose[:, 3:])[0] @ liquid.rigid_liquid_com[0]
    for step in range(80):
        liquid.step(pose, 0.01)
        _, torque = liquid.sloshing_wrench(pose, com, 0.01)
        if step >= 50:
            x = liquid.positions()[0]
            torques.append(torque[0])
            shifts.append(np.nanmean(x, axis=0) - rigid_com)
    torque, shift = np.mean(torques, axis=0), np.mean(shifts, axis=0)
    weight = np.array([0.0, 0.0, -9.81 * liquid.sim.liquid_mass()[0]])
    expected = np.cross(shift, weight)
    assert torque[0] > 0 and abs(torque[0] - expected[0]) < 0.15 * abs(expected[0]), \
        (torque, expected)
    assert np.all(np.abs(torque[1:]) < 0.2 * abs(expected[0]))
    radius = float(np.interp(fill, asset.cavity_heights, asset.cavity_radii))
    assert -shift[1] == pytest.approx(radius**2 * np.sin(theta) / (4 * fill), rel=0.3)


def test_the_pressure_force_liquid_runs_in_the_env():
    with pytest.raises(ValueError, match=r"valid: \['pbf', 'wcsph'\]"):
        gym.make("FMB-CupTransport-v1", liquid_scheme="sph")
    env = gym.make("FMB-CupTransport-v1", split="in_domain", obs_mode="state",
                   control_mode="pd_joint_pos", particle_spacing=0.006, liquid_scheme="wcsph")
    try:
        env.reset(seed=0, options={"config_index": 1})
        sim = env.unwrapped.liquid.sim
        assert sim.params.scheme == "wcsph"
        info = _hold(env, 20)
        assert info["spill_fraction"].item() == 0.0
        assert env.unwrapped.task_kwargs()["liquid_scheme"] == "wcsph"
    finally:
        env.close()
