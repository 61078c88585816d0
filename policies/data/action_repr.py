"""The 10-D end-effector action representation and its conversion to ``pd_ee_pose`` actions.

One action step is ``[x, y, z, r1 (3), r2 (3), w]``: the world-frame TCP target position (m),
the first two columns of the target rotation matrix (the continuous "6D" rotation of Zhou et
al.), and the commanded gripper width ``w`` (m). Actions come from the recorded TCP trajectory,
not from the recorded commands, so demos recorded in any control mode give the same targets
and the policy acts in absolute end-effector pose control.

Poses follow SAPIEN: position + wxyz quaternion. The Panda's ``pd_ee_pose`` controller
(mani-skill 3.0.1, ``normalize_action=False``) takes ``[p (3), euler (3), gripper (1)]`` with
``p`` in the robot root frame and the euler angles intrinsic "XYZ" (transforms3d ``rxyz``) of
the root-frame rotation; the gripper command is normalized to [-1, 1] (closed .. open).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from mani_skill.utils.geometry.rotation_conversions import (
    euler_angles_to_matrix,
    matrix_to_euler_angles,
    quaternion_to_matrix,
)

ACTION_DIM = 10
POS = slice(0, 3)
POSE = slice(0, 9)  # position + 6D rotation
ROT = slice(3, 9)
GRIP = 9
# Where the low level's poses are expressed: the world, or the frame of the episode's current
# goal pose (the grasp, then the place keyframe). In the goal frame a trajectory that ends at
# the goal ends at the identity wherever the cup stands and however it is grasped, so a few
# demos cover the workspace; the world frame keeps absolute targets (the paper's choice).
ACTION_FRAMES = ("world", "goal")
# Nominal opening of the Panda hand (two fingers x 0.04 m). The width is linear in the
# normalized gripper command: -1 (close) -> 0 m, +1 (open) -> 0.08 m.
GRIPPER_OPEN_WIDTH = 0.08


def matrix_to_rot6d(matrix: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (..., 6): the first two columns, column by column."""
    return torch.cat([matrix[..., :, 0], matrix[..., :, 1]], dim=-1)


def rot6d_to_matrix(rot6d: torch.Tensor) -> torch.Tensor:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt, so any (e.g. averaged or predicted) pair of
    non-parallel vectors maps to a proper rotation."""
    a1, a2 = rot6d[..., :3], rot6d[..., 3:6]
    b1 = F.normalize(a1, dim=-1)
    b2 = F.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def orthonormalize_rot6d(rot6d: torch.Tensor) -> torch.Tensor:
    return matrix_to_rot6d(rot6d_to_matrix(rot6d))


def gripper_command_to_width(command: torch.Tensor) -> torch.Tensor:
    return (command.clamp(-1.0, 1.0) + 1.0) * 0.5 * GRIPPER_OPEN_WIDTH


def gripper_width_to_command(width: torch.Tensor) -> torch.Tensor:
    return (2.0 * width / GRIPPER_OPEN_WIDTH - 1.0).clamp(-1.0, 1.0)


def pose_to_9d(pose: torch.Tensor) -> torch.Tensor:
    """(..., 7) SAPIEN pose (p, wxyz) -> (..., 9) position + 6D rotation."""
    return torch.cat([pose[..., :3], matrix_to_rot6d(quaternion_to_matrix(pose[..., 3:7]))], -1)


def _goal_rotation(goal: torch.Tensor, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The goal's position and rotation matrix, with singleton axes added so that a (B, 9)
    goal applies to every step of a (B, T, D) sequence."""
    goal = goal.to(like)
    while goal.ndim < like.ndim:
        goal = goal.unsqueeze(-2)
    return goal[..., POS], rot6d_to_matrix(goal[..., ROT])


def to_goal_frame(poses: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """World-frame pose vectors (..., D >= 9: position, 6D rotation, then any other channels,
    left as they are) -> the same poses in the frame of ``goal`` (..., 9):
    ``p' = R_g^T (p - p_g)``, ``R' = R_g^T R``."""
    goal_pos, goal_rot = _goal_rotation(goal, poses)
    inv = goal_rot.transpose(-1, -2)
    out = poses.clone()
    out[..., POS] = (inv @ (poses[..., POS] - goal_pos).unsqueeze(-1)).squeeze(-1)
    out[..., ROT] = matrix_to_rot6d(inv @ rot6d_to_matrix(poses[..., ROT]))
    return out


def from_goal_frame(poses: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`to_goal_frame`."""
    goal_pos, goal_rot = _goal_rotation(goal, poses)
    out = poses.clone()
    out[..., POS] = (goal_rot @ poses[..., POS].unsqueeze(-1)).squeeze(-1) + goal_pos
    out[..., ROT] = matrix_to_rot6d(goal_rot @ rot6d_to_matrix(poses[..., ROT]))
    return out


def check_action_frame(frame: str) -> None:
    if frame not in ACTION_FRAMES:
        raise ValueError(f"action_frame {frame!r} invalid; valid: {list(ACTION_FRAMES)}")


def tcp_to_actions(tcp_pose: torch.Tensor, gripper_command: torch.Tensor) -> torch.Tensor:
    """World TCP poses (..., 7) and normalized gripper commands (...,) -> 10-D actions."""
    return torch.cat([pose_to_9d(tcp_pose), gripper_command_to_width(gripper_command)[..., None]],
                     dim=-1)


def actions_to_pd_ee_pose(actions: torch.Tensor, root_pose: torch.Tensor) -> torch.Tensor:
    """10-D world-frame actions (..., 10) -> ``pd_ee_pose`` actions (..., 7).

    ``root_pose`` (..., 7) is the robot root's world pose (``agent.robot.pose.raw_pose``); the
    controller wants the target in that frame. The rotation is re-orthonormalized first.
    """
    actions = actions.float()
    root_pose = root_pose.float().to(actions.device)
    while root_pose.ndim < actions.ndim:
        root_pose = root_pose.unsqueeze(-2)
    root_rot = quaternion_to_matrix(root_pose[..., 3:7])  # world <- root
    root_inv = root_rot.transpose(-1, -2)
    pos = (root_inv @ (actions[..., POS] - root_pose[..., :3]).unsqueeze(-1)).squeeze(-1)
    rot = root_inv @ rot6d_to_matrix(actions[..., ROT])
    euler = matrix_to_euler_angles(rot, "XYZ")
    grip = gripper_width_to_command(actions[..., GRIP])
    return torch.cat([pos, euler, grip[..., None]], dim=-1)


def pd_ee_pose_to_actions(ee_actions: torch.Tensor, root_pose: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`actions_to_pd_ee_pose` (for recorded ``pd_ee_pose`` commands)."""
    root_pose = root_pose.float().to(ee_actions.device)
    while root_pose.ndim < ee_actions.ndim:
        root_pose = root_pose.unsqueeze(-2)
    root_rot = quaternion_to_matrix(root_pose[..., 3:7])
    pos = (root_rot @ ee_actions[..., :3].unsqueeze(-1)).squeeze(-1) + root_pose[..., :3]
    rot = root_rot @ euler_angles_to_matrix(ee_actions[..., 3:6], "XYZ")
    return torch.cat([pos, matrix_to_rot6d(rot), gripper_command_to_width(ee_actions[..., 6:7])],
                     dim=-1)


def rotation_angle_deg(rot6d_a: torch.Tensor, rot6d_b: torch.Tensor) -> torch.Tensor:
    """Geodesic angle (deg) between the rotations of two 6D representations."""
    rel = rot6d_to_matrix(rot6d_a).transpose(-1, -2) @ rot6d_to_matrix(rot6d_b)
    cos = ((rel.diagonal(dim1=-2, dim2=-1).sum(-1) - 1.0) * 0.5).clamp(-1.0, 1.0)
    return torch.rad2deg(torch.arccos(cos))


def rigid_augment(chunks: torch.Tensor, max_shift: float, max_yaw_rad: float,
                  generator: torch.Generator | None = None) -> torch.Tensor:
    """Move each (N, T, 10) chunk rigidly: a yaw about world z through the chunk's first
    position, then a horizontal and vertical shift, each drawn uniformly per chunk. A rigidly
    moved smooth trajectory is still a smooth trajectory, so this widens the coverage of a few
    demos without inventing motions. The gripper channel is untouched."""
    n = chunks.shape[0]
    shift = (torch.rand(n, 1, 3, generator=generator) * 2 - 1) * max_shift
    yaw = (torch.rand(n, generator=generator) * 2 - 1) * max_yaw_rad
    cos, sin = torch.cos(yaw), torch.sin(yaw)
    rz = torch.zeros(n, 3, 3)
    rz[:, 0, 0], rz[:, 0, 1], rz[:, 1, 0], rz[:, 1, 1], rz[:, 2, 2] = cos, -sin, sin, cos, 1.0
    rz = rz.to(chunks)
    out = chunks.clone()
    origin = chunks[:, :1, POS]
    out[..., POS] = (chunks[..., POS] - origin) @ rz.transpose(1, 2) + origin + shift.to(chunks)
    for col in (slice(3, 6), slice(6, 9)):  # the two rotation-matrix columns
        out[..., col] = chunks[..., col] @ rz.transpose(1, 2)
    return out
