from __future__ import annotations

import gymnasium as gym
import h5py
import numpy as np
import pytest
import torch
from mani_skill.utils.geometry.rotation_conversions import euler_angles_to_matrix, random_rotations

import fmb_tasks  # noqa: F401
from policies.data.action_repr import (
    actions_to_pd_ee_pose,
    check_action_frame,
    from_goal_frame,
    matrix_to_rot6d,
    pd_ee_pose_to_actions,
    pose_to_9d,
    rigid_augment,
    rot6d_to_matrix,
    rotation_angle_deg,
    tcp_to_actions,
    to_goal_frame,
)


def test_rot6d_round_trip_and_gram_schmidt():
    rot = random_rotations(64, dtype=torch.float64)
    torch.testing.assert_close(rot6d_to_matrix(matrix_to_rot6d(rot)), rot)
    noisy = matrix_to_rot6d(rot) + 0.05 * torch.randn(64, 6, dtype=torch.float64)
    fixed = rot6d_to_matrix(noisy)
    eye = torch.eye(3, dtype=torch.float64).expand(64, 3, 3)
    torch.testing.assert_close(fixed.transpose(1, 2) @ fixed, eye)
    torch.testing.assert_close(torch.linalg.det(fixed), torch.ones(64, dtype=torch.float64))
    # Gram-Schmidt keeps the first column's direction.
    first = noisy[:, :3] / noisy[:, :3].norm(dim=-1, keepdim=True)
    torch.testing.assert_close(fixed[..., 0], first)


def test_pd_ee_pose_conversion_round_trip_with_offset_root():
    root = torch.tensor([[0.3, -0.2, 0.1, *torch.nn.functional.normalize(
        torch.tensor([0.9, 0.1, 0.0, 0.4]), dim=0)]])
    ee = torch.cat([torch.randn(20, 3) * 0.3, (torch.rand(20, 3) - 0.5) * 2.0,
                    torch.tensor([1.0, -1.0]).repeat(10)[:, None]], dim=-1)
    back = actions_to_pd_ee_pose(pd_ee_pose_to_actions(ee, root), root)
    torch.testing.assert_close(back[:, :3], ee[:, :3], atol=1e-5, rtol=0)
    torch.testing.assert_close(euler_angles_to_matrix(back[:, 3:6], "XYZ"),
                               euler_angles_to_matrix(ee[:, 3:6], "XYZ"), atol=1e-5, rtol=0)
    torch.testing.assert_close(back[:, 6], ee[:, 6])


def test_converted_recorded_actions_track_in_the_env(scripted_demo):
    with h5py.File(scripted_demo) as f:
        group = f["traj_0"]
        recorded = torch.as_tensor(group["actions"][:])
        tcp = torch.as_tensor(group["obs"]["extra"]["tcp_pose"][:])
    env = gym.make("FMB-CupTransport-v1", split="train", obs_mode="state_dict",
                   control_mode="pd_ee_pose", fluid=False)
    steps = recorded.shape[0]
    try:
        def execute(action_of_step) -> torch.Tensor:
            env.reset(seed=0, options={"config_index": 0})
            root = env.unwrapped.agent.robot.pose.raw_pose
            poses = []
            for t in range(steps):
                obs, *_ = env.step(actions_to_pd_ee_pose(action_of_step(t, root), root))
                poses.append(obs["extra"]["tcp_pose"][0])
            return torch.stack(poses)

        # 1) The recorded pd_ee_pose commands through the 10-D representation and back
        #    reproduce the recorded episode.
        exact = execute(lambda t, root: pd_ee_pose_to_actions(recorded[t:t + 1], root))
        assert (exact[:, :3] - tcp[1:, :3]).norm(dim=-1).max() < 1e-3
        # 2) Actions derived from the recorded TCP path (3 steps ahead, as the training
        #    labels) make the controller follow that path.
        derived = execute(lambda t, root: tcp_to_actions(tcp[min(t + 3, steps)][None],
                                                         recorded[t:t + 1, -1]))
        pos_err = (derived[:, :3] - tcp[1:, :3]).norm(dim=-1)
        rot_err = rotation_angle_deg(pose_to_9d(derived)[:, 3:9], pose_to_9d(tcp[1:])[:, 3:9])
        assert pos_err.mean() < 5e-3 and pos_err[-20:].max() < 5e-3, pos_err.max()
        assert rot_err.median() < 2.0
        assert np.isfinite(pos_err.numpy()).all()
    finally:
        env.close()


def test_rigid_augment_moves_chunks_rigidly_and_keeps_the_gripper():
    gen = torch.Generator().manual_seed(3)
    t = torch.linspace(0, 1, 32)
    rot = random_rotations(32, dtype=torch.float32)
    chunk = torch.cat([torch.stack([0.3 * t, 0.1 * t**2, 0.2 + 0.05 * t], -1),
                       matrix_to_rot6d(rot), torch.rand(32, 1)], -1)[None].repeat(64, 1, 1)
    moved = rigid_augment(chunk, 0.05, np.radians(30), gen)
    pos, pos2 = chunk[..., :3], moved[..., :3]
    # Distances between all steps, and relative rotations between steps, are unchanged.
    def distances(p: torch.Tensor) -> torch.Tensor:
        return (p[:, :, None] - p[:, None]).norm(dim=-1)

    assert torch.allclose(distances(pos), distances(pos2), atol=1e-5)
    r, r2 = rot6d_to_matrix(chunk[..., 3:9]), rot6d_to_matrix(moved[..., 3:9])
    rel = r[:, :1].transpose(-1, -2) @ r
    rel2 = r2[:, :1].transpose(-1, -2) @ r2
    assert torch.allclose(rel, rel2, atol=1e-5)
    assert torch.equal(moved[..., 9], chunk[..., 9])
    # The move is a yaw about z: the z axis of every rotation keeps its height component.
    assert torch.allclose(r[..., 2, :], r2[..., 2, :], atol=1e-5)
    shift = moved[:, 0, :3] - chunk[:, 0, :3]
    assert shift.abs().max() <= 0.05 + 1e-6 and shift.abs().max() > 0.02
    assert not torch.allclose(r, r2, atol=1e-3)


def _random_poses(n: int) -> torch.Tensor:
    quat = torch.nn.functional.normalize(torch.randn(n, 4), dim=-1)
    return torch.cat([torch.rand(n, 3) - 0.5, quat], dim=-1)


def test_goal_frame_round_trip_and_the_goal_maps_to_the_identity():
    torch.manual_seed(0)
    goal = tcp_to_actions(_random_poses(5), torch.ones(5))[:, :9]
    poses = tcp_to_actions(_random_poses(5 * 7).reshape(5, 7, 7), torch.zeros(5, 7))
    local = to_goal_frame(poses, goal)  # a (B, 9) goal applies to every step of (B, T, 10)
    torch.testing.assert_close(from_goal_frame(local, goal), poses, atol=1e-5, rtol=0)
    torch.testing.assert_close(local[..., 9], poses[..., 9])  # the gripper is not a pose
    at_goal = to_goal_frame(goal, goal)
    torch.testing.assert_close(at_goal[:, :3], torch.zeros(5, 3), atol=1e-6, rtol=0)
    torch.testing.assert_close(rot6d_to_matrix(at_goal[:, 3:9]), torch.eye(3).expand(5, 3, 3),
                               atol=1e-5, rtol=0)
    # Rigid: distances between poses are kept.
    torch.testing.assert_close((local[:, 1:, :3] - local[:, :-1, :3]).norm(dim=-1),
                               (poses[:, 1:, :3] - poses[:, :-1, :3]).norm(dim=-1),
                               atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match=r"valid: \['world', 'goal'\]"):
        check_action_frame("base")
