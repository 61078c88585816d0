"""Pose helpers (numpy).  Poses are (x, y, z, qw, qx, qy, qz) as in SAPIEN (wxyz quaternions)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def as_pose_array(poses: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    """Validate (n, 7) poses, normalise the quaternions; raise ValueError otherwise."""
    p = np.asarray(poses, dtype=np.float64)
    if p.shape == (7,) and n == 1:
        p = p[None]
    if p.shape != (n, 7):
        raise ValueError(f"cup_poses must have shape ({n}, 7) = x,y,z,qw,qx,qy,qz, got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("cup_poses contain NaN or inf; poses must be finite")
    norm = np.linalg.norm(p[:, 3:], axis=1)
    if np.any(norm < 1e-6):
        raise ValueError("cup_poses quaternions must be non-zero (wxyz)")
    out = p.copy()
    out[:, 3:] /= norm[:, None]
    return out


def quat_to_matrix(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """(..., 4) wxyz unit quaternions -> (..., 3, 3) rotation matrices."""
    q = np.asarray(q, dtype=np.float64)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    m = np.empty(q.shape[:-1] + (3, 3))
    m[..., 0, 0] = 1 - 2 * (y * y + z * z)
    m[..., 0, 1] = 2 * (x * y - w * z)
    m[..., 0, 2] = 2 * (x * z + w * y)
    m[..., 1, 0] = 2 * (x * y + w * z)
    m[..., 1, 1] = 1 - 2 * (x * x + z * z)
    m[..., 1, 2] = 2 * (y * z - w * x)
    m[..., 2, 0] = 2 * (x * z - w * y)
    m[..., 2, 1] = 2 * (y * z + w * x)
    m[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return m


def slerp(q0: NDArray[np.float64], q1: NDArray[np.float64], a: float) -> NDArray[np.float64]:
    """Spherical linear interpolation between (n, 4) wxyz quaternions, shortest arc."""
    q0 = np.asarray(q0, dtype=np.float64)
    q1 = np.asarray(q1, dtype=np.float64).copy()
    dot = np.sum(q0 * q1, axis=-1)
    q1[dot < 0] *= -1.0
    dot = np.abs(dot)
    out = np.empty_like(q0)
    lin = dot > 0.9995  # nearly parallel: normalised lerp avoids division by ~0
    if np.any(lin):
        v = q0[lin] + a * (q1[lin] - q0[lin])
        out[lin] = v / np.linalg.norm(v, axis=-1, keepdims=True)
    if np.any(~lin):
        th = np.arccos(np.clip(dot[~lin], -1.0, 1.0))
        st = np.sin(th)
        w0 = np.sin((1 - a) * th) / st
        w1 = np.sin(a * th) / st
        out[~lin] = w0[:, None] * q0[~lin] + w1[:, None] * q1[~lin]
    return out


def axis_angle_quat(axis: NDArray[np.float64] | list[float], angle: float) -> NDArray[np.float64]:
    """wxyz quaternion for a rotation of ``angle`` rad about ``axis``."""
    ax = np.asarray(axis, dtype=np.float64)
    ax = ax / np.linalg.norm(ax)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * ax])
