"""Multi-view RGB-D -> one coloured point cloud in the robot base frame, cropping, and the
RVT-style SE(3) augmentation (translation + yaw) applied to cloud and target alike.

Conventions (checked against the renderer's own position buffer in the tests): depth images
are int16 millimetres along the optical axis, 0 where nothing was rendered; ``intrinsic_cv``
maps a camera-frame point to pixel coordinates in which pixel (u, v) spans [u, u + 1), so its
centre is u + 0.5; ``extrinsic_cv`` maps world to OpenCV camera coordinates.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch

from policies.keyframe.rotation import quat_to_matrix, rot_z


@dataclass
class PointCloud:
    """A batch of clouds padded to a common size: ``points`` (B, N, 3) in m, ``colors``
    (B, N, 3) in [0, 1], ``valid`` (B, N) bool. Invalid entries are ignored everywhere."""

    points: torch.Tensor
    colors: torch.Tensor
    valid: torch.Tensor

    def to(self, device: torch.device | str) -> PointCloud:
        return PointCloud(self.points.to(device), self.colors.to(device), self.valid.to(device))


def depth_to_camera_points(depth_m: torch.Tensor, intrinsic: torch.Tensor) -> torch.Tensor:
    """(B, H, W) depth in m and (B, 3, 3) OpenCV intrinsics -> (B, H*W, 3) camera-frame points
    (OpenCV axes: x right, y down, z forward), pixel centres at +0.5."""
    batch, height, width = depth_m.shape
    v, u = torch.meshgrid(torch.arange(height, dtype=depth_m.dtype, device=depth_m.device) + 0.5,
                          torch.arange(width, dtype=depth_m.dtype, device=depth_m.device) + 0.5,
                          indexing="ij")
    fx, fy = intrinsic[:, 0, 0, None, None], intrinsic[:, 1, 1, None, None]
    cx, cy = intrinsic[:, 0, 2, None, None], intrinsic[:, 1, 2, None, None]
    x = (u[None] - cx) / fx * depth_m
    y = (v[None] - cy) / fy * depth_m
    return torch.stack([x, y, depth_m], dim=-1).reshape(batch, height * width, 3)


def camera_to_world(points: torch.Tensor, extrinsic_cv: torch.Tensor) -> torch.Tensor:
    """(B, N, 3) OpenCV camera points and (B, 3, 4) world->camera extrinsics -> world points."""
    rotation, translation = extrinsic_cv[:, :, :3], extrinsic_cv[:, :, 3]
    # x_cam = R x_world + t  =>  x_world = R^T (x_cam - t); row vectors: (x_cam - t) @ R.
    return (points - translation[:, None, :]) @ rotation


def world_to_base(points: torch.Tensor, base_pos: Sequence[float] | torch.Tensor,
                  base_quat: Sequence[float] | torch.Tensor) -> torch.Tensor:
    """World points (..., 3) -> robot base frame, for a base pose (pos, wxyz quat)."""
    pos = torch.as_tensor(base_pos, dtype=points.dtype, device=points.device)
    rotation = quat_to_matrix(torch.as_tensor(base_quat, dtype=points.dtype,
                                              device=points.device))
    return (points - pos) @ rotation


def base_to_world(points: torch.Tensor, base_pos: Sequence[float] | torch.Tensor,
                  base_quat: Sequence[float] | torch.Tensor) -> torch.Tensor:
    pos = torch.as_tensor(base_pos, dtype=points.dtype, device=points.device)
    rotation = quat_to_matrix(torch.as_tensor(base_quat, dtype=points.dtype,
                                              device=points.device))
    return points @ rotation.T + pos


def _tensor(value: Any) -> torch.Tensor:
    return value if torch.is_tensor(value) else torch.as_tensor(value)


def fuse_cameras(obs: Mapping[str, Any], cameras: Sequence[str],
                 base_pos: Sequence[float], base_quat: Sequence[float],
                 max_depth: float = 2.0) -> PointCloud:
    """Fuse the cameras of a batched ManiSkill rgbd observation into one base-frame cloud.

    ``obs`` needs ``sensor_data/<cam>/{rgb,depth}`` ((B, H, W, 3) uint8, (B, H, W, 1) int16 mm)
    and ``sensor_param/<cam>/{intrinsic_cv,extrinsic_cv}``; torch tensors or numpy arrays.
    Pixels without depth or farther than ``max_depth`` are marked invalid.
    """
    missing = [c for c in cameras if c not in obs["sensor_data"]]
    if missing:
        raise ValueError(f"cameras {missing} are not in the observation; it has "
                         f"{', '.join(obs['sensor_data'])}")
    points, colors, valid = [], [], []
    for cam in cameras:
        data, param = obs["sensor_data"][cam], obs["sensor_param"][cam]
        depth = _tensor(data["depth"]).to(torch.float32)[..., 0] / 1000.0
        rgb = _tensor(data["rgb"]).to(torch.float32) / 255.0
        intrinsic = _tensor(param["intrinsic_cv"]).to(torch.float32)
        extrinsic = _tensor(param["extrinsic_cv"]).to(torch.float32)
        world = camera_to_world(depth_to_camera_points(depth, intrinsic), extrinsic)
        points.append(world_to_base(world, base_pos, base_quat))
        colors.append(rgb.reshape(rgb.shape[0], -1, 3))
        flat = depth.reshape(depth.shape[0], -1)
        valid.append((flat > 0) & (flat <= max_depth))
    return PointCloud(torch.cat(points, 1), torch.cat(colors, 1), torch.cat(valid, 1))


def crop(cloud: PointCloud, box_min: Sequence[float] | torch.Tensor,
         box_max: Sequence[float] | torch.Tensor) -> PointCloud:
    """Invalidate the points outside an axis-aligned box (per batch row if (B, 3) bounds)."""
    lo = torch.as_tensor(box_min, dtype=cloud.points.dtype, device=cloud.points.device)
    hi = torch.as_tensor(box_max, dtype=cloud.points.dtype, device=cloud.points.device)
    if lo.dim() == 2:
        lo, hi = lo[:, None], hi[:, None]
    inside = ((cloud.points >= lo) & (cloud.points <= hi)).all(-1)
    return PointCloud(cloud.points, cloud.colors, cloud.valid & inside)


def random_se3_augmentation(
    cloud: PointCloud, target_pos: torch.Tensor, target_rot: torch.Tensor,
    max_translation: Sequence[float], max_yaw_deg: float, pivot: Sequence[float],
    generator: torch.Generator | None = None,
) -> tuple[PointCloud, torch.Tensor, torch.Tensor, torch.Tensor]:
    """RVT's augmentation: the same random rigid motion of each sample's cloud and target.

    Per sample, a yaw ``theta ~ U(-max_yaw, max_yaw)`` about the vertical axis through
    ``pivot`` (the workspace centre, so the scene stays in the box; equivalently a yaw about
    the base z axis followed by a translation), then a translation ``t ~ U(-max_t, max_t)``:
    ``p' = Rz(theta) (p - pivot) + pivot + t``, and target rotation ``R' = Rz(theta) R``.
    ``target_pos`` (B, 3), ``target_rot`` (B, 3, 3). Returns the new cloud, target pos and
    rot, and the (B, 4, 4) transforms applied.
    """
    batch = cloud.points.shape[0]
    device, dtype = cloud.points.device, cloud.points.dtype
    yaw = (torch.rand(batch, generator=generator) * 2 - 1) * math.radians(max_yaw_deg)
    shift = (torch.rand(batch, 3, generator=generator) * 2 - 1) * torch.as_tensor(
        max_translation, dtype=torch.float32)
    rotation = rot_z(yaw).to(device=device, dtype=dtype)
    shift = shift.to(device=device, dtype=dtype)
    center = torch.as_tensor(pivot, dtype=dtype, device=device)
    offset = center - center @ rotation.transpose(1, 2) + shift  # (B, 3)
    points = cloud.points @ rotation.transpose(1, 2) + offset[:, None]
    new_pos = (rotation @ target_pos[..., None])[..., 0] + offset
    new_rot = rotation @ target_rot
    transform = torch.eye(4, dtype=dtype, device=device).repeat(batch, 1, 1)
    transform[:, :3, :3], transform[:, :3, 3] = rotation, offset
    return PointCloud(points, cloud.colors, cloud.valid), new_pos, new_rot, transform
