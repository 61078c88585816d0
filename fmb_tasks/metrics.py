"""The paper's trajectory metrics, computed from per-control-step recordings.

All functions take numpy arrays (anything ``np.asarray`` accepts) and return a plain float.

* ``orientation_error``  OE,  rad*s:   integral over the episode of the cup's tilt angle.
* ``max_tilt_angle``     MTA, degrees: worst tilt over the episode.
* ``trajectory_smoothness`` TS, m^2/s^6: (1/T) * integral of the squared end-effector jerk.

The tilt is the angle between the cup's axis of revolution and world +z, so it is in [0, pi].
The task (``FMB-CupTransport-v1``) puts ``tilt_rad`` and ``tcp_pos`` in ``info`` at every
control step, so any rollout can be scored with these functions.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def _check_dt(dt: float) -> float:
    dt = float(dt)
    if not np.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt must be a positive, finite number of seconds, got {dt}")
    return dt


def _as_1d(values: Any, name: str) -> np.ndarray:
    array = np.asarray(values, dtype=np.float64)
    if array.ndim != 1 or array.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D array, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains NaN or inf")
    return array


def trapezoid(previous: Any, current: Any, dt: float) -> Any:
    """The trapezoidal rule over one interval: the increment of OE from one sample to the next.
    Works on numpy arrays and torch tensors alike (the task accumulates it online)."""
    return 0.5 * (previous + current) * dt


def jerk(p0: Any, p1: Any, p2: Any, p3: Any, dt: float) -> Any:
    """Third finite difference of four consecutive positions, oldest first (m/s^3); numpy or
    torch."""
    return (p3 - 3.0 * p2 + 3.0 * p1 - p0) / dt**3


def orientation_error(tilt_rad: Any, dt: float) -> float:
    """Integral of the tilt angle over time (trapezoidal rule), in rad*s.

    ``tilt_rad[i]`` is the tilt at time ``i * dt``. A single sample spans no time and gives 0.
    """
    tilt = _as_1d(tilt_rad, "tilt_rad")
    dt = _check_dt(dt)
    if tilt.size < 2:
        return 0.0
    return float(np.sum(trapezoid(tilt[:-1], tilt[1:], dt)))


def max_tilt_angle(tilt_rad: Any) -> float:
    """Largest tilt over the episode, in degrees."""
    return float(np.degrees(np.max(_as_1d(tilt_rad, "tilt_rad"))))


def trajectory_smoothness(positions: Any, dt: float) -> float:
    """Mean squared jerk of the end-effector position, in m^2/s^6.

    ``positions`` has shape (T, 3), sampled every ``dt`` seconds. The jerk is the third finite
    difference (x[t+3] - 3 x[t+2] + 3 x[t+1] - x[t]) / dt^3, which is exact for cubic motion and
    second-order accurate at the centre of its stencil otherwise; the mean of its squared norm
    over the T-3 stencils approximates (1/T) * integral |jerk|^2 dt.
    """
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"positions must have shape (T, 3), got {pos.shape}")
    if pos.shape[0] < 4:
        raise ValueError(f"need at least 4 samples to estimate jerk, got {pos.shape[0]}")
    if not np.all(np.isfinite(pos)):
        raise ValueError("positions contains NaN or inf")
    dt = _check_dt(dt)
    third = jerk(pos[:-3], pos[1:-2], pos[2:-1], pos[3:], dt)
    return float(np.mean(np.sum(third**2, axis=1)))


def tilt_from_quaternion(quat_wxyz: Any) -> np.ndarray:
    """Tilt (rad) of a body's +z axis from world +z for wxyz quaternions of shape (..., 4)."""
    q = np.asarray(quat_wxyz, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    # Third row, third column of the rotation matrix: the world-z component of the body z axis.
    cos_tilt = 1.0 - 2.0 * (q[..., 1] ** 2 + q[..., 2] ** 2)
    return np.arccos(np.clip(cos_tilt, -1.0, 1.0))


def episode_metrics(tilt_rad: Any, tcp_positions: Any, dt: float) -> dict[str, float]:
    """OE, MTA and TS of one recorded episode, keyed like the paper's table columns."""
    return {
        "orientation_error": orientation_error(tilt_rad, dt),
        "max_tilt_deg": max_tilt_angle(tilt_rad),
        "trajectory_smoothness": trajectory_smoothness(tcp_positions, dt),
    }
