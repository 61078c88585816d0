"""Time scaling: limits hold, ends at rest, jerk bounded, arc-length (not index) parametrized."""

import numpy as np
import pytest

from fmb_tasks.datagen.timing import GRAVITY, CartesianPath, TimingLimits, time_parametrize

DT = 0.01  # fine sampling so finite differences resolve the profile


def _limits(**kw) -> TimingLimits:
    base = dict(joint_velocity=np.full(3, 0.8), joint_acceleration=np.full(3, 1.5),
                max_joint_jerk=20.0, max_surface_tilt_deg=4.0, max_ee_jerk=8.0,
                smoothing_time=0.2)
    base.update(kw)
    return TimingLimits(**base)


def _carry_curve() -> CartesianPath:
    # Lift, carry sideways, lower: the shape of a transport.
    return CartesianPath(np.array([[0, 0, 0], [0, 0, 0.06], [0, 0, 0.15], [0.3, 0.1, 0.15],
                                   [0.35, 0.2, 0.12], [0.35, 0.2, 0.05]]))


def _derivatives(x: np.ndarray, dt: float) -> tuple[np.ndarray, ...]:
    v = np.diff(x, axis=0) / dt
    a = np.diff(v, axis=0) / dt
    j = np.diff(a, axis=0) / dt
    return v, a, j


def test_limits_hold_and_motion_rests_at_both_ends() -> None:
    curve = _carry_curve()
    s = np.linspace(0, curve.length, 60)
    # A joint path equal to the Cartesian path: joint and end-effector limits both bite.
    timed = time_parametrize(s, curve(s), _limits(), DT, cartesian=curve)
    q = timed.qpos
    np.testing.assert_allclose(q[0], curve(0.0), atol=1e-9)
    np.testing.assert_allclose(q[-1], curve(curve.length), atol=1e-9)
    v, a, j = _derivatives(q, DT)
    assert np.abs(v).max() <= 0.8 * 1.02
    assert np.abs(a).max() <= 1.5 * 1.05
    # Jerk of the end effector (here equal to the joints) within the S-curve's bound.
    assert np.linalg.norm(j, axis=1).max() <= 8.0 * 1.15
    assert np.linalg.norm(v[:2], axis=1).max() < 2e-3
    assert np.linalg.norm(v[-2:], axis=1).max() < 2e-3
    tilt = np.rad2deg(np.arctan2(np.linalg.norm(a[:, :2], axis=1), GRAVITY + a[:, 2]))
    assert tilt.max() <= 4.0 * 1.05
    assert timed.peak["surface_tilt_deg"] <= 4.0 + 1e-6


def test_s_curve_bounds_jerk_that_bang_bang_would_not() -> None:
    # With a tiny smoothing window the same path needs far more jerk: the filter is what
    # bounds it (the limit check then dilates time), so the profiles must differ.
    curve = CartesianPath(np.array([[0, 0, 0], [0.2, 0, 0], [0.4, 0, 0]]))
    s = np.linspace(0, curve.length, 30)
    lim = _limits(max_ee_jerk=None, max_joint_jerk=1e6, max_surface_tilt_deg=None)
    smooth = time_parametrize(s, curve(s), lim, DT, cartesian=curve)
    sharp = time_parametrize(s, curve(s), _limits(max_ee_jerk=None, max_joint_jerk=1e6,
                                                  max_surface_tilt_deg=None,
                                                  smoothing_time=0.002), DT, cartesian=curve)
    assert smooth.peak["ee_jerk"] < 0.2 * sharp.peak["ee_jerk"]
    assert smooth.duration > sharp.duration  # smoothing costs time, as it must


def test_parametrized_by_arc_length_not_waypoint_index() -> None:
    curve = _carry_curve()
    even = np.linspace(0, curve.length, 50)
    uneven = np.sort(np.concatenate([[0.0, curve.length], np.random.default_rng(1).uniform(
        0, curve.length, 45)]))
    a = time_parametrize(even, curve(even), _limits(), DT, cartesian=curve)
    b = time_parametrize(uneven, curve(uneven), _limits(), DT, cartesian=curve)
    assert a.qpos.shape == b.qpos.shape
    np.testing.assert_allclose(a.qpos, b.qpos, atol=2e-4)


def test_tighter_tilt_bound_takes_longer() -> None:
    curve = _carry_curve()
    s = np.linspace(0, curve.length, 60)
    loose = time_parametrize(s, curve(s), _limits(max_surface_tilt_deg=8.0), DT, cartesian=curve)
    tight = time_parametrize(s, curve(s), _limits(max_surface_tilt_deg=2.0), DT, cartesian=curve)
    assert tight.duration > loose.duration
    assert tight.peak["surface_tilt_deg"] <= 2.0 + 1e-6


def test_bad_inputs_raise() -> None:
    with pytest.raises(ValueError, match="strictly increasing"):
        time_parametrize(np.array([0.0, 0.0]), np.zeros((2, 3)), _limits(), DT)
    with pytest.raises(ValueError, match="max_surface_tilt_deg"):
        _limits(max_surface_tilt_deg=60.0)
    with pytest.raises(ValueError, match="zero length"):
        CartesianPath(np.zeros((3, 3)))


def test_kinematic_carry_is_faster_and_leaves_the_surface_tilt_unbounded() -> None:
    from fmb_tasks.datagen.planner import planner_settings

    curve = _carry_curve()
    s = np.linspace(0, curve.length, 60)
    joints = np.concatenate([curve(s), np.zeros((len(s), 4))], axis=1)  # a 7-joint path
    aware = planner_settings("fluid-aware").carry_limits
    kinematic = planner_settings("kinematic").carry_limits
    careful = time_parametrize(s, joints, aware, DT, cartesian=curve)
    fast = time_parametrize(s, joints, kinematic, DT, cartesian=curve)
    assert careful.peak["surface_tilt_deg"] <= aware.max_surface_tilt_deg + 1e-6
    assert fast.peak["surface_tilt_deg"] > 2 * aware.max_surface_tilt_deg
    assert fast.duration < careful.duration
    with pytest.raises(ValueError, match="valid: fluid-aware, kinematic"):
        planner_settings("fast")
