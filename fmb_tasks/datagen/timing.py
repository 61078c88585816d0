"""Smooth, liquid-aware time scaling of geometric paths: TOPP-RA, then a jerk-limited S-curve.

A path is a joint-space curve ``q(s)`` parametrized by arc length ``s`` (Cartesian arc length of
the end effector when the path comes from a Cartesian curve, joint-space arc length otherwise),
never by waypoint index: unevenly spaced waypoints then give the same motion.

1. TOPP-RA (``toppra``) finds the time-optimal speed profile ``s_dot(s)`` under joint velocity and
   acceleration limits and, for transport, a linear constraint on the end-effector acceleration
   that bounds the tilt of the liquid's free surface, ``atan(a_h / (g + a_z)) <= theta``.
2. TOPP-RA's profile is bang-bang in acceleration: its jerk is unbounded and excites sloshing.
   The speed profile ``s_dot(t)`` is therefore convolved with two box filters of width ``tau``.
   Each box averages the acceleration, so acceleration stays within its previous bound, becomes
   continuous after the first box and piecewise linear after the second: jerk is bounded by
   ``2 max|s_ddot| / tau``, an S-curve. The area under ``s_dot`` (the path length) is unchanged
   and the ends stay at rest; the motion takes ``2 tau`` longer.
3. The result is checked on a dense grid against every limit (joint velocity, acceleration and
   jerk, end-effector jerk and surface tilt). Where one is exceeded (the filter can smear speed
   into a tighter region of the path), time is dilated uniformly (velocity scales by 1/k,
   acceleration by 1/k^2, jerk by 1/k^3) until all hold.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import toppra
import toppra.algorithm
import toppra.constraint
from scipy.interpolate import BSpline, CubicSpline

GRAVITY = 9.81
FINE_DT = 1e-3  # s, grid for filtering and checking


@dataclass(frozen=True)
class TimingLimits:
    joint_velocity: np.ndarray  # rad/s, per joint
    joint_acceleration: np.ndarray  # rad/s^2, per joint
    max_joint_jerk: float = 60.0  # rad/s^3, any joint
    max_surface_tilt_deg: float | None = None  # bound on atan(a_h / (g + a_z)); None: unbounded
    max_ee_jerk: float | None = None  # m/s^3 of the end-effector path; None: unbounded
    smoothing_time: float = 0.2  # s, width of each of the two box filters

    def __post_init__(self) -> None:
        if self.smoothing_time <= 0:
            raise ValueError(f"smoothing_time must be positive, got {self.smoothing_time}")
        if np.any(np.asarray(self.joint_velocity) <= 0) or np.any(
                np.asarray(self.joint_acceleration) <= 0):
            raise ValueError("joint velocity and acceleration limits must be positive")
        if self.max_surface_tilt_deg is not None and not 0 < self.max_surface_tilt_deg < 45:
            raise ValueError(f"max_surface_tilt_deg must be in (0, 45), got "
                             f"{self.max_surface_tilt_deg}")


class CartesianPath:
    """A C2 end-effector position curve through control points, parametrized by arc length.

    A clamped cubic B-spline over the control points (it starts and ends at the first and last
    point, is tangent to the first and last legs, and has continuous curvature, so a constant
    speed gives no acceleration step), resampled densely and refit against its arc length.
    """

    def __init__(self, control_points: np.ndarray, samples: int = 600) -> None:
        ctrl = np.asarray(control_points, dtype=float)
        if ctrl.ndim != 2 or ctrl.shape[1] != 3 or len(ctrl) < 2:
            raise ValueError(f"control points must be (n >= 2, 3), got {ctrl.shape}")
        degree = min(3, len(ctrl) - 1)
        inner = np.linspace(0, 1, len(ctrl) - degree + 1)
        knots = np.concatenate([np.zeros(degree), inner, np.ones(degree)])
        spline = BSpline(knots, ctrl, degree)
        u = np.linspace(0, 1, samples)
        points = spline(u)
        steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
        if steps.sum() < 1e-6:
            raise ValueError("Cartesian path has zero length")
        s = np.concatenate([[0.0], np.cumsum(steps)])
        keep = np.concatenate([[True], np.diff(s) > 1e-9])
        self.length = float(s[-1])
        self._fit = CubicSpline(s[keep], points[keep], bc_type="natural")

    def __call__(self, s: np.ndarray | float, order: int = 0) -> np.ndarray:
        return self._fit(np.clip(s, 0.0, self.length), order)


class SurfaceTiltConstraint(toppra.constraint.LinearConstraint):
    """``atan(a_h / (g + a_z)) <= theta`` for the end-effector acceleration along a path.

    With ``a = p'(s) s_ddot + p''(s) s_dot^2`` the bound ``|a_h| <= tan(theta) (g + a_z)`` is
    linear in TOPP-RA's variables ``(u, x) = (s_ddot, s_dot^2)``; the horizontal norm is replaced
    by its support function over ``directions`` unit vectors (an inscribed polygon, so the true
    bound is met within a factor cos(pi / directions)).
    """

    def __init__(self, cartesian: CartesianPath, max_tilt_deg: float, directions: int = 16):
        super().__init__()
        self.cartesian = cartesian
        tan_theta = np.tan(np.deg2rad(max_tilt_deg))
        angles = np.arange(directions) * 2 * np.pi / directions
        self._F = np.stack([np.cos(angles), np.sin(angles), -np.full(directions, tan_theta)],
                           axis=1)
        self._g = np.full(directions, tan_theta * GRAVITY)
        self.identical = True
        self.dof = -1  # acts on any joint path

    def compute_constraint_params(self, path, gridpoints, *args, **kwargs):
        a = self.cartesian(gridpoints, 1)
        b = self.cartesian(gridpoints, 2)
        c = np.zeros_like(a)
        return a, b, c, self._F, self._g, None, None


@dataclass
class TimedPath:
    """A time-parametrized joint path sampled at ``dt``; the end-effector curve when known."""

    dt: float
    qpos: np.ndarray  # (T, dof), T >= 2; qpos[0] is the start at t = 0
    ee_pos: np.ndarray | None  # (T, 3) when the path came from a Cartesian curve
    peak: dict[str, float]  # peak joint vel/acc/jerk, EE acc/jerk and surface tilt (fine grid)
    dilation: float  # uniform time stretch applied after smoothing (1 = none)

    @property
    def duration(self) -> float:
        return (len(self.qpos) - 1) * self.dt


def arc_length(waypoints: np.ndarray) -> np.ndarray:
    """Cumulative Euclidean length along ``waypoints`` (n, d), starting at 0."""
    steps = np.linalg.norm(np.diff(np.asarray(waypoints, dtype=float), axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def hold(qpos: np.ndarray, duration: float, dt: float) -> TimedPath:
    """Stay at ``qpos`` for ``duration`` (e.g. while the gripper closes)."""
    steps = max(1, int(round(duration / dt)))
    return TimedPath(dt=dt, qpos=np.repeat(np.asarray(qpos, float)[None], steps + 1, axis=0),
                     ee_pos=None, peak={}, dilation=1.0)


def _toppra_speed(path, constraints, length: float) -> tuple[np.ndarray, np.ndarray]:
    """TOPP-RA's optimal ``(t, s_dot(t))`` on the fine grid, from rest to rest."""
    gridpoints = np.linspace(0.0, length, int(np.clip(length / 0.005, 60, 400)) + 1)
    instance = toppra.algorithm.TOPPRA(constraints, path, gridpoints=gridpoints,
                                       parametrizer="ParametrizeConstAccel")
    _, sd, _ = instance.compute_parameterization(0.0, 0.0)
    if sd is None or np.any(~np.isfinite(sd)):
        raise RuntimeError("TOPP-RA found no feasible parametrization of the path")
    sd = np.maximum(sd, 0.0)
    # Constant acceleration between gridpoints: dt_i = 2 ds / (sd_i + sd_i+1).
    ds = np.diff(gridpoints)
    seg_t = 2 * ds / np.maximum(sd[:-1] + sd[1:], 1e-9)
    knots_t = np.concatenate([[0.0], np.cumsum(seg_t)])
    t = np.arange(0.0, knots_t[-1], FINE_DT)
    return t, np.interp(t, knots_t, sd)


def _box_smooth(speed: np.ndarray, width: float) -> np.ndarray:
    n = max(1, int(round(width / FINE_DT)))
    kernel = np.full(n, 1.0 / n)
    return np.convolve(speed, kernel, mode="full")


def _profile_from_speed(speed: np.ndarray, length: float) -> tuple[np.ndarray, ...]:
    s = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * FINE_DT)])
    scale = length / s[-1]  # removes the quadrature's tiny length error
    s, speed = s * scale, speed * scale
    accel = np.gradient(speed, FINE_DT)
    return s, speed, accel


def _peaks(path, cartesian: CartesianPath | None, s, sd, sdd) -> dict[str, float]:
    dq, ddq = path(s, 1), path(s, 2)
    qd = dq * sd[:, None]
    qdd = ddq * sd[:, None] ** 2 + dq * sdd[:, None]
    peaks = {
        "joint_velocity": np.abs(qd),
        "joint_acceleration": np.abs(qdd),
        "joint_jerk": float(np.abs(np.gradient(qdd, FINE_DT, axis=0)).max()),
    }
    if cartesian is not None:
        acc = cartesian(s, 1) * sdd[:, None] + cartesian(s, 2) * sd[:, None] ** 2
        peaks["ee_acceleration"] = float(np.linalg.norm(acc, axis=1).max())
        peaks["ee_jerk"] = float(np.linalg.norm(np.gradient(acc, FINE_DT, axis=0), axis=1).max())
        tilt = np.arctan2(np.linalg.norm(acc[:, :2], axis=1), GRAVITY + acc[:, 2])
        peaks["surface_tilt_deg"] = float(np.rad2deg(tilt).max())
    return peaks


def time_parametrize(path_s: np.ndarray, qpos_waypoints: np.ndarray, limits: TimingLimits,
                     dt: float, cartesian: CartesianPath | None = None) -> TimedPath:
    """Time-scale the joint path through ``qpos_waypoints`` at arc lengths ``path_s``.

    ``cartesian`` is the end-effector curve the waypoints follow (same ``s``); with it, the
    surface-tilt and end-effector jerk limits apply. Returns the motion sampled every ``dt``,
    starting and ending at rest.
    """
    s_way = np.asarray(path_s, dtype=float)
    q_way = np.asarray(qpos_waypoints, dtype=float)
    if len(s_way) != len(q_way) or len(s_way) < 2 or np.any(np.diff(s_way) <= 0):
        raise ValueError("path_s must be strictly increasing and match the waypoints")
    dof = q_way.shape[1]
    vlim = np.broadcast_to(np.asarray(limits.joint_velocity, float), (dof,))
    alim = np.broadcast_to(np.asarray(limits.joint_acceleration, float), (dof,))
    length = float(s_way[-1] - s_way[0])
    s_way = s_way - s_way[0]
    # A not-a-knot cubic spline in s: C2, so constant path speed gives continuous acceleration.
    path = toppra.SplineInterpolator(s_way, q_way)

    constraints = [toppra.constraint.JointVelocityConstraint(vlim),
                   toppra.constraint.JointAccelerationConstraint(alim)]
    if cartesian is not None and limits.max_surface_tilt_deg is not None:
        constraints.append(SurfaceTiltConstraint(cartesian, limits.max_surface_tilt_deg))
    _, speed = _toppra_speed(path, constraints, length)
    speed = np.concatenate([speed, [0.0]])
    for _ in range(2):
        speed = _box_smooth(speed, limits.smoothing_time)
    s, sd, sdd = _profile_from_speed(speed, length)

    # Uniform time dilation k: s_k(t) = s(t / k), so s_dot / k, s_ddot / k^2, jerk / k^3.
    dilation = 1.0
    for _ in range(60):
        sd_k, sdd_k = sd / dilation, sdd / dilation**2
        peaks = _peaks(path, cartesian, s, sd_k, sdd_k)
        ratios = [float((peaks["joint_velocity"] / vlim).max()),
                  float(np.sqrt((peaks["joint_acceleration"] / alim).max())),
                  float(np.cbrt(peaks["joint_jerk"] / limits.max_joint_jerk))]
        if cartesian is not None and limits.max_ee_jerk is not None:
            ratios.append(float(np.cbrt(peaks["ee_jerk"] / limits.max_ee_jerk)))
        tilt_ok = (cartesian is None or limits.max_surface_tilt_deg is None
                   or peaks["surface_tilt_deg"] <= limits.max_surface_tilt_deg)
        worst = max(ratios)
        if worst <= 1.0 + 1e-6 and tilt_ok:
            break
        dilation *= max(worst, 1.02) if worst > 1.0 else 1.02
    else:
        raise RuntimeError("time scaling could not meet the limits")

    # Sample at the control rate: t_fine = k * i * FINE_DT.
    duration = (len(s) - 1) * FINE_DT * dilation
    steps = max(1, int(np.ceil(duration / dt)))
    t_fine = np.arange(len(s)) * FINE_DT * dilation
    s_ctrl = np.interp(np.arange(steps + 1) * dt, t_fine, s)
    qpos = path(s_ctrl)
    qpos[0], qpos[-1] = q_way[0], q_way[-1]
    summary = {
        "joint_velocity": float(peaks["joint_velocity"].max()),
        "joint_acceleration": float(peaks["joint_acceleration"].max()),
        "joint_jerk": peaks["joint_jerk"],
    }
    for key in ("ee_acceleration", "ee_jerk", "surface_tilt_deg"):
        if key in peaks:
            summary[key] = peaks[key]
    return TimedPath(dt=dt, qpos=qpos, ee_pos=None if cartesian is None else cartesian(s_ctrl),
                     peak=summary, dilation=dilation)

