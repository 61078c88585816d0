"""Rotations for the keyframe policy: SAPIEN quaternions (wxyz), matrices, and the discrete
rotation bins the policy classifies.

Why euler bins relative to a side-grasp frame: RVT-2 classifies three euler angles in 5 deg
bins. Its XYZ angles have their singularity at a pitch of +-90 deg, which is exactly the
horizontal approach of a side grasp (TCP z axis horizontal), so tiny changes of the grasp
would flip roll and yaw bins there. We therefore express the TCP rotation relative to the
canonical side grasp ``R0 = Ry(90 deg)`` (approach along +x, fingers closing along y) and
decompose ``R @ R0^T = Rz(yaw) Ry(pitch) Rx(roll)``. Side grasps of upright cups, and the
upright place pose, then have pitch = roll = 0 and the yaw of the approach direction, far from
the singularity (which now sits at top-down grasps, not used by this task). All three angles
keep their own bins, so tilted grasps remain representable: nothing task-specific is baked in
besides the choice of reference frame.
"""

from __future__ import annotations

import math

import torch

# Canonical side grasp: TCP z (approach) along base +x, TCP y (finger closing) along base y.
SIDE_GRASP_REFERENCE = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) wxyz quaternions (normalised here) -> (..., 3, 3) rotation matrices."""
    q = q / torch.linalg.norm(q, dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], dim=-1).reshape(*q.shape[:-1], 3, 3)


def matrix_to_quat(m: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrices -> (..., 4) wxyz quaternions with w >= 0."""
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    # Shepperd's method: pick the largest of the four candidate denominators for stability.
    candidates = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22,
                              1 - m00 + m11 - m22, 1 - m00 - m11 + m22], dim=-1)
    best = candidates.argmax(-1)
    s = torch.sqrt(torch.clamp(candidates.gather(-1, best[..., None])[..., 0], min=1e-12)) * 2
    out = torch.empty(*m.shape[:-2], 4, dtype=m.dtype, device=m.device)
    options = [
        torch.stack([0.25 * s, (m[..., 2, 1] - m[..., 1, 2]) / s,
                     (m[..., 0, 2] - m[..., 2, 0]) / s, (m[..., 1, 0] - m[..., 0, 1]) / s], -1),
        torch.stack([(m[..., 2, 1] - m[..., 1, 2]) / s, 0.25 * s,
                     (m[..., 0, 1] + m[..., 1, 0]) / s, (m[..., 0, 2] + m[..., 2, 0]) / s], -1),
        torch.stack([(m[..., 0, 2] - m[..., 2, 0]) / s, (m[..., 0, 1] + m[..., 1, 0]) / s,
                     0.25 * s, (m[..., 1, 2] + m[..., 2, 1]) / s], -1),
        torch.stack([(m[..., 1, 0] - m[..., 0, 1]) / s, (m[..., 0, 2] + m[..., 2, 0]) / s,
                     (m[..., 1, 2] + m[..., 2, 1]) / s, 0.25 * s], -1),
    ]
    for i, option in enumerate(options):
        out = torch.where((best == i)[..., None], option, out)
    out = out / torch.linalg.norm(out, dim=-1, keepdim=True)
    return torch.where(out[..., :1] < 0, -out, out)


def rot_z(angle: torch.Tensor) -> torch.Tensor:
    """(...) angles (rad) -> (..., 3, 3) rotations about z."""
    c, s = torch.cos(angle), torch.sin(angle)
    zero, one = torch.zeros_like(angle), torch.ones_like(angle)
    return torch.stack([c, -s, zero, s, c, zero, zero, zero, one], -1).reshape(
        *angle.shape, 3, 3)


def _rot_y(angle: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(angle), torch.sin(angle)
    zero, one = torch.zeros_like(angle), torch.ones_like(angle)
    return torch.stack([c, zero, s, zero, one, zero, -s, zero, c], -1).reshape(
        *angle.shape, 3, 3)


def _rot_x(angle: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(angle), torch.sin(angle)
    zero, one = torch.zeros_like(angle), torch.ones_like(angle)
    return torch.stack([one, zero, zero, zero, c, -s, zero, s, c], -1).reshape(
        *angle.shape, 3, 3)


def matrix_to_grasp_euler(m: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) TCP rotations -> (..., 3) (yaw, pitch, roll) in rad, relative to the side
    grasp reference (see module docstring)."""
    rel = m @ SIDE_GRASP_REFERENCE.to(m).transpose(-1, -2)
    yaw = torch.atan2(rel[..., 1, 0], rel[..., 0, 0])
    pitch = torch.asin(torch.clamp(-rel[..., 2, 0], -1.0, 1.0))
    roll = torch.atan2(rel[..., 2, 1], rel[..., 2, 2])
    return torch.stack([yaw, pitch, roll], dim=-1)


def grasp_euler_to_matrix(angles: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`matrix_to_grasp_euler`."""
    yaw, pitch, roll = angles.unbind(-1)
    rel = rot_z(yaw) @ _rot_y(pitch) @ _rot_x(roll)
    return rel @ SIDE_GRASP_REFERENCE.to(angles)


def angles_to_bins(angles: torch.Tensor, num_bins: int) -> torch.Tensor:
    """Angles (rad, any range) -> bin indices in [0, num_bins); bin i covers
    [-pi + i w, -pi + (i + 1) w) with w = 2 pi / num_bins."""
    width = 2 * math.pi / num_bins
    wrapped = torch.remainder(angles + math.pi, 2 * math.pi)
    return torch.clamp(torch.floor(wrapped / width).long(), 0, num_bins - 1)


def bins_to_angles(bins: torch.Tensor, num_bins: int) -> torch.Tensor:
    """Bin indices -> the bins' centre angles (rad) in [-pi, pi)."""
    width = 2 * math.pi / num_bins
    return -math.pi + (bins.to(torch.float32) + 0.5) * width


def quat_to_bins(q: torch.Tensor, num_bins: int) -> torch.Tensor:
    """(..., 4) wxyz -> (..., 3) long bin indices of (yaw, pitch, roll)."""
    return angles_to_bins(matrix_to_grasp_euler(quat_to_matrix(q)), num_bins)


def bins_to_quat(bins: torch.Tensor, num_bins: int) -> torch.Tensor:
    """(..., 3) bin indices of (yaw, pitch, roll) -> (..., 4) wxyz at the bin centres."""
    return matrix_to_quat(grasp_euler_to_matrix(bins_to_angles(bins, num_bins)))


def rotation_error_deg(q_pred: torch.Tensor, q_true: torch.Tensor) -> torch.Tensor:
    """Geodesic angle (deg) between two batches of wxyz quaternions (sign-invariant)."""
    q_pred = q_pred / torch.linalg.norm(q_pred, dim=-1, keepdim=True)
    q_true = q_true / torch.linalg.norm(q_true, dim=-1, keepdim=True)
    dot = torch.clamp((q_pred * q_true).sum(-1).abs(), max=1.0)
    return torch.rad2deg(2 * torch.acos(dot))
