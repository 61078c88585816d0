"""The paper's metrics against trajectories whose answers are known in closed form."""

import numpy as np
import pytest

from fmb_tasks import metrics


def test_orientation_error_of_constant_and_linear_tilt():
    dt = 0.05
    # Constant 0.1 rad for 2 s (41 samples spanning 40 intervals): 0.2 rad*s.
    assert metrics.orientation_error(np.full(41, 0.1), dt) == pytest.approx(0.2, rel=1e-12)
    # A ramp is integrated exactly by the trapezoid rule: 0.5 * 0.3 rad * 2 s.
    ramp = np.linspace(0.0, 0.3, 41)
    assert metrics.orientation_error(ramp, dt) == pytest.approx(0.3, rel=1e-12)


def test_orientation_error_of_a_sine_converges():
    # integral_0^pi sin(t) dt = 2; trapezoid error is O(dt^2) ~ 1e-5 here.
    t = np.linspace(0.0, np.pi, 1001)
    assert metrics.orientation_error(np.sin(t), t[1] - t[0]) == pytest.approx(2.0, abs=1e-5)


def test_single_sample_spans_no_time():
    assert metrics.orientation_error([0.4], 0.05) == 0.0


def test_max_tilt_in_degrees():
    assert metrics.max_tilt_angle([0.0, np.pi / 6, 0.1]) == pytest.approx(30.0)


def test_smoothness_of_cubic_motion_is_exact():
    # x(t) = a t^3 / 6 has constant jerk a along x: mean squared jerk = a^2.
    dt, a = 0.05, 0.8
    t = np.arange(60) * dt
    positions = np.zeros((60, 3))
    positions[:, 0] = a * t**3 / 6
    positions[:, 2] = 0.3 + 0.1 * t - 0.2 * t**2  # quadratic terms carry no jerk
    assert metrics.trajectory_smoothness(positions, dt) == pytest.approx(a**2, rel=1e-9)


def test_smoothness_of_a_sinusoid_matches_analytic_mean():
    # x = A sin(w t): jerk = -A w^3 cos(w t), mean square over whole periods = A^2 w^6 / 2.
    amplitude, omega, dt = 0.05, 2 * np.pi, 0.001
    t = np.arange(0, 2.0 + 3 * dt, dt)
    positions = np.zeros((t.size, 3))
    positions[:, 1] = amplitude * np.sin(omega * t)
    expected = amplitude**2 * omega**6 / 2
    assert metrics.trajectory_smoothness(positions, dt) == pytest.approx(expected, rel=1e-3)


def test_straight_line_at_constant_speed_is_perfectly_smooth():
    positions = np.outer(np.arange(30), [0.01, -0.02, 0.005])
    assert metrics.trajectory_smoothness(positions, 0.05) == pytest.approx(0.0, abs=1e-12)


def test_tilt_from_quaternion():
    angle = 0.3
    about_x = [np.cos(angle / 2), np.sin(angle / 2), 0.0, 0.0]
    about_z = [np.cos(1.0), 0.0, 0.0, np.sin(1.0)]  # yaw does not tilt
    tilts = metrics.tilt_from_quaternion(np.array([about_x, about_z]))
    np.testing.assert_allclose(tilts, [angle, 0.0], atol=1e-7)


@pytest.mark.parametrize("call", [
    lambda: metrics.orientation_error([0.1, 0.2], 0.0),
    lambda: metrics.orientation_error([], 0.1),
    lambda: metrics.orientation_error([0.1, np.nan], 0.1),
    lambda: metrics.trajectory_smoothness(np.zeros((3, 3)), 0.1),
    lambda: metrics.trajectory_smoothness(np.zeros((10, 2)), 0.1),
])
def test_bad_inputs_raise(call):
    with pytest.raises(ValueError):
        call()


def test_episode_metrics_keys():
    result = metrics.episode_metrics(np.zeros(10), np.zeros((10, 3)), 0.05)
    assert set(result) == {"orientation_error", "max_tilt_deg", "trajectory_smoothness"}
