"""Keyframe policy geometry without a simulator: unprojection, z-buffered orthographic
rendering, heatmap lifting, rotation bins, augmentation, config validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from policies.keyframe import render
from policies.keyframe.configuration_keyframe import KeyframeConfig, get_config
from policies.keyframe.inference import phase_id
from policies.keyframe.pointcloud import (
    PointCloud,
    crop,
    fuse_cameras,
    random_se3_augmentation,
)
from policies.keyframe.rotation import (
    bins_to_angles,
    bins_to_quat,
    grasp_euler_to_matrix,
    matrix_to_grasp_euler,
    matrix_to_quat,
    quat_to_bins,
    quat_to_matrix,
    rot_z,
)

BASE_POS = (-0.615, 0.0, 0.0)
BASE_QUAT = (1.0, 0.0, 0.0, 0.0)


def _camera_looking_down(eye: tuple[float, float, float], size: int = 8, f: float = 10.0):
    """OpenCV intrinsics/extrinsics of a camera at ``eye`` looking along world -z, image x
    along world +x (so camera y is world -y)."""
    intrinsic = np.array([[f, 0, size / 2], [0, f, size / 2], [0, 0, 1]], dtype=np.float32)
    rotation = np.diag([1.0, -1.0, -1.0])  # world -> camera axes
    extrinsic = np.concatenate([rotation, -rotation @ np.array(eye)[:, None]], 1)
    return intrinsic, extrinsic.astype(np.float32)


def test_fusion_puts_a_depth_plane_at_its_base_frame_location():
    size, eye, distance = 8, (0.3, -0.1, 0.5), 0.4  # a table plane 0.4 m below the camera
    intrinsic, extrinsic = _camera_looking_down(eye, size)
    depth = np.full((1, size, size, 1), int(distance * 1000), dtype=np.int16)
    depth[0, 0, 0, 0] = 0  # no return there
    obs = {"sensor_data": {"cam": {"rgb": np.zeros((1, size, size, 3), np.uint8),
                                   "depth": depth}},
           "sensor_param": {"cam": {"intrinsic_cv": intrinsic[None],
                                    "extrinsic_cv": extrinsic[None]}}}
    cloud = fuse_cameras(obs, ["cam"], BASE_POS, BASE_QUAT)
    points = cloud.points[0].reshape(size, size, 3)
    assert not cloud.valid[0, 0] and cloud.valid[0, 1:].all()
    # Every point lies on the plane, in the base frame (base at world x = -0.615).
    torch.testing.assert_close(cloud.points[0, 1:, 2], torch.full((size * size - 1,), 0.1),
                               atol=1e-6, rtol=0)
    # Pixel (u, v) has its centre at u + 0.5: pixel (4, 4)'s centre is 0.5 px off the axis.
    expected = torch.tensor([eye[0] + 0.5 / 10 * distance - BASE_POS[0],
                             eye[1] - 0.5 / 10 * distance, 0.1])
    torch.testing.assert_close(points[4, 4], expected, atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match="cam"):
        fuse_cameras(obs, ["hand_camera"], BASE_POS, BASE_QUAT)


def _cloud(points, colors) -> PointCloud:
    p = torch.tensor(points, dtype=torch.float32)[None]
    return PointCloud(p, torch.tensor(colors, dtype=torch.float32)[None],
                      torch.ones(p.shape[:2], dtype=torch.bool))


def test_orthographic_zbuffer_keeps_the_nearest_point():
    # Two points above the same top-view pixel, the upper one red; one point far off in x.
    cloud = _cloud([[0.05, 0.05, -0.5], [0.05, 0.05, 0.5], [-0.95, 0.05, 0.0],
                    [0.0, 0.0, 3.0]],  # outside the box: dropped
                   [[0, 0, 1], [1, 0, 0], [0, 1, 0], [1, 1, 1]])
    center, half = torch.zeros(1, 3), torch.ones(1, 3)
    views = render.check_views(["top", "front", "side"])
    images = render.render_views(cloud, center, half, views, size=4)
    top, front = images[0, 0], images[0, 1]
    # top: u = x, v = y; (0.05, 0.05) -> pixel (2, 2). The camera is above: z = 0.5 wins.
    torch.testing.assert_close(top[0:3, 2, 2], torch.tensor([1.0, 0.0, 0.0]))
    assert top[3, 2, 2] == pytest.approx(0.25)  # depth (1 - 0.5) / 2
    torch.testing.assert_close(top[4:7, 2, 2], torch.tensor([0.05, 0.05, 0.5]))
    assert top[7].sum() == 2  # occupied pixels: the pair and the far-x point
    assert top[7, 2, 0] == 1 and top[1, 2, 0] == 1  # x = -0.95 -> column 0, green
    # From the front (u = y, v = -z) the pair is split by z into two rows, both visible.
    assert front[7].sum() == 3
    # An empty pixel reads far and unoccupied.
    assert top[3, 0, 0] == 1 and top[7, 0, 0] == 0


def test_zbuffer_front_view_occlusion():
    # Same (y, z), different x: the front camera (at +x) sees the larger x.
    cloud = _cloud([[-0.5, 0.1, 0.1], [0.6, 0.1, 0.1]], [[0, 0, 1], [1, 0, 0]])
    images = render.render_views(cloud, torch.zeros(1, 3), torch.ones(1, 3),
                                 render.check_views(["front"]), 8)
    occupied = images[0, 0, 7].nonzero()
    assert len(occupied) == 1
    v, u = occupied[0].tolist()
    torch.testing.assert_close(images[0, 0, 0:3, v, u], torch.tensor([1.0, 0.0, 0.0]))


@pytest.mark.parametrize("size", [8, 16])
def test_lifting_recovers_a_planted_point_exactly(size):
    views = render.check_views(list(render.VIEWS))
    # A non-cubic box: the lifting works in box coordinates.
    center, half = torch.tensor([[0.6, 0.0, 0.2]]), torch.tensor([[0.4, 0.4, 0.25]])
    cell = torch.tensor([[3, size - 2, 5]])
    planted = center + ((cell + 0.5) / size * 2 - 1) * half
    norm = render.normalize(planted[:, None], center, half)[:, 0]
    logits = torch.zeros(1, len(views), size, size)
    for i, view in enumerate(views):
        u, v = render.project(norm, view, size)[0].floor().long().tolist()
        logits[0, i, v, u] = 8.0
    lifted, _ = render.lift_heatmaps(logits, views)
    torch.testing.assert_close(center + lifted * half, planted, atol=1e-6, rtol=0)
    # The Gaussian training targets peak at the same pixels.
    targets = render.target_heatmaps(norm, views, size, sigma_px=1.0)
    torch.testing.assert_close(targets.flatten(2).sum(-1), torch.ones(1, len(views)))
    assert torch.equal(targets.flatten(2).argmax(-1), logits.flatten(2).argmax(-1))


def test_rotation_bins_round_trip():
    bins = 72
    generator = torch.Generator().manual_seed(0)
    # Pitch lives in [-90, 90] deg: bins 18..53 are the representable ones.
    idx = torch.stack([torch.randint(0, bins, (200,), generator=generator),
                       torch.randint(19, 53, (200,), generator=generator),
                       torch.randint(0, bins, (200,), generator=generator)], -1)
    assert torch.equal(quat_to_bins(bins_to_quat(idx, bins), bins), idx)
    angles = bins_to_angles(idx, bins)
    m = grasp_euler_to_matrix(angles)
    torch.testing.assert_close(matrix_to_grasp_euler(m), angles, atol=1e-5, rtol=0)
    torch.testing.assert_close(quat_to_matrix(matrix_to_quat(m)), m, atol=1e-5, rtol=0)


def test_side_grasps_sit_at_zero_pitch_and_roll():
    # The scripted side grasp: approach along the base->cup direction, R = Rz(yaw) Ry(90 deg).
    yaw = torch.tensor([-2.5, -0.4, 0.0, 1.1, 3.0])
    ry = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    angles = matrix_to_grasp_euler(rot_z(yaw) @ ry)
    torch.testing.assert_close(angles[:, 0], yaw, atol=1e-6, rtol=0)
    torch.testing.assert_close(angles[:, 1:], torch.zeros(5, 2), atol=1e-6, rtol=0)


def test_augmentation_moves_cloud_and_target_together():
    generator = torch.Generator().manual_seed(3)
    points = torch.rand(2, 50, 3) * 0.5
    target_pos = points[:, 7].clone()  # the target sits on a point of the cloud
    target_rot = quat_to_matrix(torch.tensor([[0.7, 0.1, 0.7, -0.1], [1.0, 0.0, 0.0, 0.0]]))
    cloud = PointCloud(points, torch.rand(2, 50, 3), torch.ones(2, 50, dtype=torch.bool))
    new, pos, rot, transform = random_se3_augmentation(
        cloud, target_pos, target_rot, (0.1, 0.1, 0.05), 45.0, (0.6, 0.0, 0.2), generator)
    torch.testing.assert_close(new.points[:, 7], pos)  # still on the same point
    # Rigid: pairwise distances kept, a yaw only (z unchanged up to the shift).
    def distances(p: torch.Tensor) -> torch.Tensor:
        return torch.linalg.norm(p[:, :, None] - p[:, None], dim=-1)

    torch.testing.assert_close(distances(new.points), distances(points), atol=1e-5, rtol=0)
    yaw = torch.atan2(transform[:, 1, 0], transform[:, 0, 0])
    assert (yaw.abs() <= math.radians(45)).all() and (yaw.abs() > 0).all()
    torch.testing.assert_close(rot, transform[:, :3, :3] @ target_rot)
    # The target's pose relative to the cloud is unchanged.
    torch.testing.assert_close(rot.transpose(1, 2) @ (new.points - pos[:, None]).transpose(1, 2),
                               target_rot.transpose(1, 2) @ (points - target_pos[:, None])
                               .transpose(1, 2), atol=1e-5, rtol=0)


def test_crop_invalidates_points_outside_the_box():
    cloud = _cloud([[0.5, 0.0, 0.1], [1.5, 0.0, 0.1], [0.5, 0.0, -0.2]], [[0, 0, 0]] * 3)
    cropped = crop(cloud, (0.2, -0.4, -0.03), (1.0, 0.4, 0.45))
    assert cropped.valid[0].tolist() == [True, False, False]


def test_bad_names_raise_with_the_valid_choices():
    with pytest.raises(ValueError, match="paper, cpu"):
        get_config("gpu")
    with pytest.raises(ValueError, match="top, front, side"):
        KeyframeConfig(views=("top", "bottom"))
    with pytest.raises(ValueError, match="before_grasp, after_grasp"):
        phase_id("carry")
    with pytest.raises(ValueError, match="before_grasp"):
        phase_id(2)
    with pytest.raises(ValueError, match="rot6d, bins"):
        KeyframeConfig(rotation_head="quaternion")
    config = get_config("cpu")
    assert KeyframeConfig.from_dict(config.to_dict()) == config
    with pytest.raises(ValueError, match="unknown keyframe config fields"):
        KeyframeConfig.from_dict({**config.to_dict(), "rotation": "bins"})
    # Checkpoints made before the rename name the virtual views' size image_size.
    old = config.to_dict()
    old["image_size"] = old.pop("view_size")
    assert KeyframeConfig.from_dict(old) == config and config.view_size == 32
    with pytest.raises(ValueError, match=r"^view_size 30 must be a multiple of patch_size 4$"):
        KeyframeConfig.from_dict({**old, "image_size": 30})
