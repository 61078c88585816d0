"""Where the low-level policy's goal end-effector pose comes from.

The low-level policy is conditioned on a goal TCP pose (world frame, SAPIEN p + wxyz): the
grasp pose until the grasp, then the place pose. In the full system a learned keyframe policy
supplies it; for the standalone low-level evaluation an oracle reads it from the simulator:
``"planner"`` (:class:`PlannerGoalProvider`, the demo pipeline's own grasp and place poses, so
the goals come from the training distribution) or ``"scripted"`` (:class:`OracleGoalProvider`,
one fixed side grasp). **Both oracles are privileged** (they see the scene's geometry); results
with them measure the low-level controller alone, not the whole system.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
import torch
from transforms3d.euler import euler2quat


def side_grasp_quaternion(position: torch.Tensor, robot_base_xy: torch.Tensor) -> torch.Tensor:
    """(B, 4) wxyz: the side grasp that approaches ``position`` (B, 3) horizontally along the
    line from the robot base (B, 2), fingers closing horizontally (TCP z = approach
    direction, TCP y = world z x approach); the scripted mover's grasp."""
    d = position[:, :2].double() - robot_base_xy.to(position.device).double()
    yaw = torch.atan2(d[:, 1], d[:, 0])
    # Rz(yaw) @ Ry(90 deg) as a quaternion: q(Rz) * q(Ry).
    half = 0.5 * yaw
    c, s = torch.cos(half), torch.sin(half)
    r = torch.tensor(0.5 ** 0.5, dtype=torch.float64)  # cos 45 deg = sin 45 deg
    quat = torch.stack([c * r, -s * r, c * r, s * r], dim=-1)
    return quat.to(position.dtype)


class GoalProvider(Protocol):
    def reset(self, env: Any) -> None:
        """Start of an episode (the env is already reset)."""

    def __call__(self, obs: Any, step: int, grasp_commanded: torch.Tensor) -> torch.Tensor:
        """(num_envs, 7) world goal pose for this step. ``grasp_commanded`` (num_envs,) bool
        says whether the policy has already commanded the gripper closed (the training
        labels switch from the grasp to the place goal at that step)."""


class OracleGoalProvider:
    """Privileged grasp/place poses, from the scripted reference's geometry (side grasp at 55%
    of the cup height, place above the platform centre)."""

    def reset(self, env: Any) -> None:
        from policies.scripted import ScriptedTransportPolicy

        base = env.unwrapped
        if base.num_envs != 1:
            raise ValueError(f"the oracle goal supports one env (CPU backend), got "
                             f"{base.num_envs}")
        script = ScriptedTransportPolicy(control_dt=base.control_dt)
        script.reset(env)
        # The script's segments: hover, pre-grasp, grasp, close, lift, carry, lower, open, ...
        quat = np.array(euler2quat(*script.euler_xyz, axes="rxyz"))
        grasp, place = script.segments[2].target, script.segments[6].target
        self.poses = torch.tensor(np.stack([np.concatenate([grasp, quat]),
                                            np.concatenate([place, quat])]), dtype=torch.float32)

    def __call__(self, obs: Any, step: int, grasp_commanded: torch.Tensor) -> torch.Tensor:
        return torch.where(grasp_commanded.reshape(-1, 1).cpu(), self.poses[1], self.poses[0])


class PlannerGoalProvider(OracleGoalProvider):
    """Privileged grasp/place poses from the demo generator's planner (the expert's plan for
    this episode: judged antipodal grasp, mplib + TOPP-RA). The demos' keyframes are these
    poses as executed, so the goal matches what the policy was trained on."""

    def __init__(self, grasps_to_plan: int = 4) -> None:
        self.grasps_to_plan = grasps_to_plan
        self.failure: str | None = None

    def reset(self, env: Any) -> None:
        from policies.expert import plan_transport

        plan, self.failure = plan_transport(env, self.grasps_to_plan)
        if plan is None:
            # No plan: the scripted geometry's poses, with the reason kept in ``failure``.
            super().reset(env)
            return
        self.poses = torch.tensor(np.stack([plan.grasp_pose, plan.place_pose]),
                                  dtype=torch.float32)


class FixedGoalProvider:
    """A given (num_envs, 2, 7) pair of grasp and place poses (tests, external planners)."""

    def __init__(self, poses: torch.Tensor) -> None:
        self.poses = torch.as_tensor(poses, dtype=torch.float32)

    def reset(self, env: Any) -> None:
        pass

    def __call__(self, obs: Any, step: int, grasp_commanded: torch.Tensor) -> torch.Tensor:
        return torch.where(grasp_commanded.reshape(-1, 1).cpu(), self.poses[:, 1],
                           self.poses[:, 0])


GOAL_PROVIDERS: dict[str, type] = {"planner": PlannerGoalProvider,
                                   "scripted": OracleGoalProvider}


def make_goal_provider(name: str) -> GoalProvider:
    if name not in GOAL_PROVIDERS:
        raise ValueError(f"unknown goal provider {name!r}; valid: {list(GOAL_PROVIDERS)}")
    return GOAL_PROVIDERS[name]()
