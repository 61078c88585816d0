"""A privileged, scripted reference for FMB-CupTransport-v1.

It reads the cup and platform from the simulator and drives the end effector in absolute pose
control (``pd_ee_pose``) through side-grasp waypoints with minimum-jerk timing:
hover -> pre-grasp -> grasp -> close -> lift -> carry -> lower -> open -> retreat.

This is not the paper's planner (that is the demo-generation pipeline's mplib + TOPP-RA
planner); it is the simplest competent mover, used to exercise the task end to end and as a
smoke-test expert. It plans no collision avoidance beyond lifting over the platform.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from transforms3d.euler import euler2mat, mat2euler

from policies.base import Policy

GRIPPER_OPEN = 1.0  # normalized pd_joint_pos mimic gripper command
GRIPPER_CLOSED = -1.0


def min_jerk(tau: np.ndarray) -> np.ndarray:
    """Minimum-jerk time scaling s(tau) on [0, 1], with zero velocity and acceleration at ends."""
    tau = np.clip(tau, 0.0, 1.0)
    return tau**3 * (10 - 15 * tau + 6 * tau**2)


@dataclass(frozen=True)
class Segment:
    target: np.ndarray  # TCP position, world frame
    duration: float  # s
    gripper: float


@dataclass
class ScriptedTransportPolicy:
    """Waypoint script for one env (CPU backend); ``act(step)`` returns a pd_ee_pose action."""

    control_dt: float
    standoff: float = 0.10  # m behind the grasp point before the approach
    lift_clearance: float = 0.08  # m the cup's bottom clears the platform top while carrying
    speed: float = 0.15  # m/s average speed of the carry segment (sets its duration)

    def reset(self, env) -> None:
        base = env.unwrapped
        cup_p = base.cup.pose.p[0].cpu().numpy()
        goal = base.goal_pos[0].cpu().numpy()
        height = float(base.cup_height[0])
        self.root_p = base.agent.robot.pose.p[0].cpu().numpy()
        tcp0 = base.agent.tcp.pose.p[0].cpu().numpy()

        # Approach horizontally along the line from the robot base to the cup, fingers closing
        # horizontally: TCP z (approach) = d, TCP y = z_world x d.
        d = cup_p[:2] - self.root_p[:2]
        d = np.array([*(d / np.linalg.norm(d)), 0.0])
        yaw = np.arctan2(d[1], d[0])
        rotation = euler2mat(0.0, 0.0, yaw) @ euler2mat(0.0, np.pi / 2, 0.0)
        self.euler_xyz = np.array(mat2euler(rotation, "rxyz"))

        grasp_z = cup_p[2] + 0.55 * height
        grasp = np.array([cup_p[0], cup_p[1], grasp_z]) - 0.01 * d
        pre = grasp - self.standoff * d
        carry_z = goal[2] + 0.55 * height + self.lift_clearance
        lift = np.array([grasp[0], grasp[1], max(carry_z, grasp_z + 0.05)])
        place = np.array([goal[0], goal[1], goal[2] + 0.55 * height + 0.004]) - 0.01 * d
        above_place = np.array([place[0], place[1], lift[2]])
        retreat = place - self.standoff * d
        carry_time = max(1.5, np.linalg.norm(above_place - lift) / self.speed)
        # Reach the pre-grasp from above: a straight line from the start pose can sweep the hand
        # through a wide cup and knock it over.
        hover = np.array([pre[0], pre[1], max(tcp0[2], grasp_z + 0.12)])
        self.segments = [
            Segment(hover, max(1.2, np.linalg.norm(hover - tcp0) / 0.2), GRIPPER_OPEN),
            Segment(pre, 1.2, GRIPPER_OPEN),
            Segment(grasp, 1.2, GRIPPER_OPEN),
            Segment(grasp, 0.8, GRIPPER_CLOSED),
            Segment(lift, 1.5, GRIPPER_CLOSED),
            Segment(above_place, carry_time, GRIPPER_CLOSED),
            Segment(place, 1.5, GRIPPER_CLOSED),
            Segment(place, 0.8, GRIPPER_OPEN),
            Segment(retreat, 1.2, GRIPPER_OPEN),
            Segment(retreat + np.array([0, 0, 0.08]), 1.0, GRIPPER_OPEN),
        ]
        self.start = tcp0
        self.num_steps = int(np.ceil(sum(s.duration for s in self.segments) / self.control_dt))

    def target_at(self, t: float) -> tuple[np.ndarray, float]:
        start = self.start
        for segment in self.segments:
            if t <= segment.duration:
                s = float(min_jerk(np.array(t / segment.duration)))
                return start + s * (segment.target - start), segment.gripper
            t -= segment.duration
            start = segment.target
        return self.segments[-1].target, self.segments[-1].gripper

    def act(self, step: int) -> torch.Tensor:
        position, gripper = self.target_at((step + 1) * self.control_dt)
        action = np.concatenate([position - self.root_p, self.euler_xyz, [gripper]])
        return torch.as_tensor(action, dtype=torch.float32)[None]


class ScriptedPolicy(Policy):
    """The privileged waypoint reference behind the :class:`Policy` interface."""

    control_mode = "pd_ee_pose"
    name = "scripted"

    def reset(self, env: Any) -> None:
        self._script = ScriptedTransportPolicy(control_dt=env.unwrapped.control_dt)
        self._script.reset(env)

    @property
    def num_steps(self) -> int:
        return self._script.num_steps

    def act(self, obs: Any, step: int) -> torch.Tensor:
        return self._script.act(min(step, self._script.num_steps))
