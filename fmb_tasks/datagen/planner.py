"""Grasp-to-place motion planning with mplib, time-scaled for a liquid-filled cup.

This stands in for cuRobo. For a judged grasp it plans, in the robot's joint space:

1. reach: current configuration -> pre-grasp (``pregrasp_distance`` back along the approach), by
   mplib's screw motion, else two screw motions via a hover pose, with the table, platform and
   cup as point-cloud obstacles (RRT-Connect is avoided: it cannot be seeded in mplib 0.1.1);
2. approach: a straight line to the grasp; close the gripper;
3. transport: lift, carry and lower along one C2 Cartesian curve (``timing.CartesianPath``)
   with the hand's orientation fixed, so the cup stays upright; IK along the curve every
   ``ik_spacing`` metres, each solve seeded by the previous one (``carry_path="joint"``
   instead joins the lift and the descent by a straight line in joint space, so the hand's
   orientation drifts on the way, as under a planner without an orientation constraint);
4. release, then retreat back along the approach and up.

Every segment is time-scaled by ``timing.time_parametrize`` (TOPP-RA with joint limits; for the
transport also the surface-tilt bound, then the jerk-limited S-curve). Several place poses on
the platform are tried per grasp and the cheapest feasible plan is kept.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mplib
import numpy as np
from transforms3d.axangles import axangle2mat
from transforms3d.quaternions import axangle2quat, mat2quat, qmult, quat2mat

from fmb_tasks.datagen.grasps import GraspCandidate
from fmb_tasks.datagen.scene import SceneGeometry
from fmb_tasks.datagen.stage_clock import StageClock
from fmb_tasks.datagen.timing import (
    CartesianPath,
    TimedPath,
    TimingLimits,
    arc_length,
    hold,
    time_parametrize,
)

GRIPPER_OPEN = 1.0
GRIPPER_CLOSED = -1.0
MOVE_GROUP = "panda_hand_tcp"
ARM_DOF = 7
# Panda datasheet limits (rad/s, rad/s^2), the same numbers mplib reads from the URDF/SRDF.
PANDA_VELOCITY = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
PANDA_ACCELERATION = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])
PANDA_JERK = np.array([7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0])  # rad/s^3


def _default_free() -> TimingLimits:
    return TimingLimits(joint_velocity=0.35 * PANDA_VELOCITY,
                        joint_acceleration=0.1 * PANDA_ACCELERATION,
                        max_joint_jerk=40.0, smoothing_time=0.2)


def _default_carry() -> TimingLimits:
    return TimingLimits(joint_velocity=0.3 * PANDA_VELOCITY,
                        joint_acceleration=0.08 * PANDA_ACCELERATION,
                        max_joint_jerk=30.0, max_surface_tilt_deg=4.0, max_ee_jerk=10.0,
                        smoothing_time=0.25)


def _kinematic_carry() -> TimingLimits:
    """The carry timed for the arm alone: joint velocity, acceleration and jerk limits, no
    bound on the liquid's surface tilt or the hand's jerk.  A planner that knows nothing of
    the liquid (the paper's cuRobo) produces such motions; the screens then have to catch the
    ones that spill."""
    return TimingLimits(joint_velocity=PANDA_VELOCITY,
                        joint_acceleration=0.5 * PANDA_ACCELERATION,
                        max_joint_jerk=200.0, smoothing_time=0.05)


def _panda_limits_carry() -> TimingLimits:
    """The carry as fast as the Panda's datasheet allows: full joint velocity and
    acceleration, the smallest joint's jerk limit for every joint, short smoothing.  The
    upper end of what a liquid-unaware planner can do to the cup."""
    return TimingLimits(joint_velocity=PANDA_VELOCITY, joint_acceleration=PANDA_ACCELERATION,
                        max_joint_jerk=float(PANDA_JERK.min()), smoothing_time=0.01)


#: How the transport is timed: ``fluid-aware`` (surface-tilt and hand-jerk bounds, the
#: default), ``kinematic`` (arm limits only, at half the acceleration: the "w/o Traj.
#: Filter" ablation's planner) or ``panda-limits`` (the arm's full datasheet limits).
CARRY_TIMINGS = ("fluid-aware", "kinematic", "panda-limits")
_LIQUID_UNAWARE = {"kinematic": _kinematic_carry, "panda-limits": _panda_limits_carry}
#: The transport's path: ``cartesian`` (one curve with the hand's orientation fixed, the
#: default) or ``joint`` (a straight line in joint space between the lift and the descent, as
#: a planner without an orientation constraint gives it: the held cup tilts on the way).
CARRY_PATHS = ("cartesian", "joint")


@dataclass(frozen=True)
class PlannerSettings:
    pregrasp_distance: float = 0.08  # m back along the approach
    carry_clearance: float = 0.04  # m between the cup's bottom and the platform top
    retreat_distance: float = 0.08  # m back along the approach after release
    retreat_lift: float = 0.05  # m up at the end of the retreat
    place_samples: int = 4  # place positions tried on the platform (the centre first)
    place_margin: float = 0.01  # m between the cup's footprint and the platform edge
    ik_spacing: float = 0.01  # m between IK solves along Cartesian segments
    close_time: float = 0.6  # s holding still while the gripper closes
    release_time: float = 0.5  # s holding still while it opens
    max_steps: int = 290  # control steps the whole plan may take (the episode has 300)
    free_limits: TimingLimits = field(default_factory=_default_free)
    carry_limits: TimingLimits = field(default_factory=_default_carry)
    carry_path: str = "cartesian"  # CARRY_PATHS
    joint_step: float = 0.02  # rad: largest joint change between waypoints of a joint line


def check_carry(carry_timing: str, carry_path: str) -> None:
    if carry_timing not in CARRY_TIMINGS:
        raise ValueError(f"unknown carry timing {carry_timing!r}; valid: "
                         f"{', '.join(CARRY_TIMINGS)}")
    if carry_path not in CARRY_PATHS:
        raise ValueError(f"unknown carry path {carry_path!r}; valid: {', '.join(CARRY_PATHS)}")
    if carry_path == "joint" and carry_timing not in _LIQUID_UNAWARE:
        # The surface-tilt bound is a constraint along a Cartesian curve; a joint line has none.
        valid = " or ".join(map(repr, _LIQUID_UNAWARE))
        raise ValueError(f"carry path 'joint' has no Cartesian curve to bound the surface tilt "
                         f"on; valid with it: carry timing {valid}, got {carry_timing!r}")


def planner_settings(carry_timing: str = "fluid-aware",
                     carry_path: str = "cartesian") -> PlannerSettings:
    """Planner settings with the transport timed as ``carry_timing`` (see CARRY_TIMINGS)
    along a ``carry_path`` (see CARRY_PATHS)."""
    check_carry(carry_timing, carry_path)
    if carry_timing in _LIQUID_UNAWARE:
        return PlannerSettings(carry_limits=_LIQUID_UNAWARE[carry_timing](),
                               carry_path=carry_path)
    return PlannerSettings()


@dataclass
class Segment:
    name: str
    motion: TimedPath
    gripper: float


@dataclass
class Plan:
    segments: list[Segment]
    grasp_pose: np.ndarray  # planned TCP pose at the grasp (pos + wxyz), world
    place_pose: np.ndarray  # planned TCP pose at the release, world
    place_xy: np.ndarray
    carry_peak: dict[str, float]

    def actions(self) -> np.ndarray:
        """pd_joint_pos actions (T, 8): arm joint targets and the gripper command per step.

        Each segment's first sample is the previous segment's last, so it is skipped."""
        rows = []
        for segment in self.segments:
            for q in segment.motion.qpos[1:]:
                rows.append(np.concatenate([q, [segment.gripper]]))
        return np.asarray(rows, dtype=np.float32)

    @property
    def num_steps(self) -> int:
        return sum(len(s.motion.qpos) - 1 for s in self.segments)

    @property
    def cost(self) -> float:
        """Duration (s) plus a penalty on the transport's peak jerk (m/s^3)."""
        dt = self.segments[0].motion.dt
        return self.num_steps * dt + 0.02 * self.carry_peak.get("ee_jerk", 0.0)

    def step_of(self, name: str) -> int:
        """Index of the first action of segment ``name`` in ``actions()``."""
        step = 0
        for segment in self.segments:
            if segment.name == name:
                return step
            step += len(segment.motion.qpos) - 1
        raise KeyError(name)


class PlanningError(RuntimeError):
    """No feasible plan for this grasp; the message is the rejection reason."""


def _box_surface(centre: np.ndarray, half: np.ndarray, spacing: float) -> np.ndarray:
    axes = [np.arange(-h, h + 1e-9, spacing) if h > spacing / 2 else np.zeros(1) for h in half]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    on_face = np.any(np.isclose(np.abs(grid), half, atol=spacing / 2), axis=1)
    return grid[on_face] + centre


class TransportPlanner:
    def __init__(self, env, settings: PlannerSettings = PlannerSettings()) -> None:
        base = env.unwrapped
        agent = base.agent
        self.settings = settings
        self.control_dt = float(base.control_dt)
        self.planner = mplib.Planner(
            urdf=agent.urdf_path, srdf=agent.urdf_path.replace(".urdf", ".srdf"),
            user_link_names=[link.get_name() for link in agent.robot.get_links()],
            user_joint_names=[joint.get_name() for joint in agent.robot.get_active_joints()],
            move_group=MOVE_GROUP,
            joint_vel_limits=PANDA_VELOCITY, joint_acc_limits=PANDA_ACCELERATION)
        root = agent.robot.pose.raw_pose[0].cpu().numpy().astype(np.float64)
        self.base_pose = root
        self.planner.set_base_pose(root)
        self._tcp_index = self.planner.link_name_2_idx[MOVE_GROUP]
        self._joint_limits = np.asarray(self.planner.joint_limits, dtype=np.float64)
        self._rng = np.random.default_rng(0)
        self.clock = StageClock()  # time scaling vs the rest of planning, read by the pipeline

    # --------------------------------------------------------------- kinematics --
    def _to_base(self, pose: np.ndarray) -> np.ndarray:
        return self.planner.transform_goal_to_wrt_base(np.asarray(pose, dtype=np.float64))

    def tcp_pose(self, qpos: np.ndarray) -> np.ndarray:
        """World TCP pose (pos + wxyz) of a full (9-D) configuration."""
        model = self.planner.pinocchio_model
        model.compute_forward_kinematics(np.asarray(qpos, dtype=np.float64))
        local = model.get_link_pose(self._tcp_index)  # in the robot base frame
        rot = quat2mat(self.base_pose[3:])
        return np.concatenate([rot @ local[:3] + self.base_pose[:3],
                               qmult(self.base_pose[3:], local[3:])])

    def _ik_seeded(self, pose: np.ndarray, seed: np.ndarray) -> np.ndarray | None:
        """A configuration near ``seed`` reaching ``pose`` (world), within joint limits."""
        result, success, _ = self.planner.pinocchio_model.compute_IK_CLIK(
            self._tcp_index, self._to_base(pose), np.asarray(seed, dtype=np.float64))
        if not success or not self.planner.wrap_joint_limit(result):
            return None
        reached = self.tcp_pose(result)
        if np.linalg.norm(reached[:3] - pose[:3]) > 2e-3 or abs(reached[3:] @ pose[3:]) < 0.9995:
            return None
        return result

    def _ik_near(self, pose: np.ndarray, seed: np.ndarray) -> np.ndarray | None:
        """Seeded IK, else restarts from random configurations drawn from the plan's own
        generator, keeping the solution nearest the seed. (mplib's ``IK`` restarts from an
        unseeded C++ generator, which would make plans depend on earlier episodes.)"""
        solved = self._ik_seeded(pose, seed)
        if solved is not None:
            return solved
        low, high = self._joint_limits[:, 0], self._joint_limits[:, 1]
        solutions = []
        for _ in range(8):
            start = np.asarray(seed, np.float64).copy()
            start[:ARM_DOF] = self._rng.uniform(low[:ARM_DOF], high[:ARM_DOF])
            solved = self._ik_seeded(pose, start)
            if solved is not None:
                solutions.append(solved)
        if not solutions:
            return None
        return min(solutions, key=lambda q: np.abs(q[:ARM_DOF] - seed[:ARM_DOF]).max())

    def _ik_path(self, positions: np.ndarray, quats: np.ndarray, seed: np.ndarray,
                 what: str, check_collision: bool) -> np.ndarray:
        path = []
        q = np.asarray(seed, dtype=np.float64)
        for position, quat in zip(positions, quats):
            solved = self._ik_near(np.concatenate([position, quat]), q)
            if solved is None:
                raise PlanningError(f"IK: no continuous solution along the {what}")
            if np.abs(solved[:ARM_DOF] - q[:ARM_DOF]).max() > 0.25:
                raise PlanningError(f"IK: the arm flips configuration along the {what}")
            if check_collision and self.planner.check_for_env_collision(qpos=solved,
                                                                        with_point_cloud=True):
                raise PlanningError(f"collision: the arm hits the scene along the {what}")
            path.append(solved)
            q = solved
        return np.asarray(path)

    # ---------------------------------------------------------------- obstacles --
    def _obstacles(self, geometry: SceneGeometry, with_cup: bool) -> np.ndarray:
        spacing = 0.015
        xs = np.arange(geometry.robot_base[0] + 0.2, 0.45, spacing)
        ys = np.arange(-0.6, 0.6, spacing)
        table = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
        table = np.column_stack([table, np.full(len(table), geometry.table_z - 0.01)])
        half = np.array([geometry.platform_half_size, geometry.platform_half_size,
                         geometry.platform_height / 2])
        platform = _box_surface(np.array([*geometry.platform_center, half[2]]), half, 0.01)
        clouds = [table, platform]
        if with_cup:
            clouds.append(geometry.cup_surface_points())
        return np.concatenate(clouds)

    # ------------------------------------------------------------------ planning --
    def place_candidates(self, geometry: SceneGeometry, rng: np.random.Generator) -> np.ndarray:
        reach = geometry.platform_half_size - geometry.max_radius - self.settings.place_margin
        centre = geometry.platform_center
        points = [centre]
        for _ in range(self.settings.place_samples - 1):
            points.append(centre + rng.uniform(-1, 1, 2) * max(reach, 0.0))
        return np.asarray(points)

    def _reach(self, start: np.ndarray, pre_pose: np.ndarray) -> np.ndarray:
        """Joint waypoints from ``start`` to the pre-grasp, avoiding the scene: a screw motion,
        else two via a hover pose above the pre-grasp. Both are deterministic; mplib's
        RRT-Connect is not (its sampler cannot be seeded in mplib 0.1.1), and an evaluation
        must give the same plan for the same episode."""
        kwargs = dict(use_point_cloud=True, wrt_world=True, time_step=self.control_dt)
        result = self.planner.plan_screw(pre_pose, start.copy(), **kwargs)
        if result["status"] == "Success":
            return np.asarray(result["position"])
        hover = pre_pose.copy()
        hover[2] += 0.12
        first = self.planner.plan_screw(hover, start.copy(), **kwargs)
        if first["status"] == "Success":
            mid = np.concatenate([first["position"][-1], start[ARM_DOF:]])
            second = self.planner.plan_screw(pre_pose, mid, **kwargs)
            if second["status"] == "Success":
                return np.concatenate([first["position"], second["position"]])
            result = second
        else:
            result = first
        raise PlanningError(f"reach: no collision-free path to the pre-grasp "
                            f"({result['status']})")

    def _timed_joint_path(self, waypoints: np.ndarray, limits: TimingLimits) -> TimedPath:
        keep = np.concatenate([[True], np.linalg.norm(np.diff(waypoints, axis=0), axis=1)
                               > 1e-6])
        waypoints = waypoints[keep]
        if len(waypoints) < 2:
            return hold(waypoints[0], self.control_dt, self.control_dt)
        try:
            with self.clock("time_scaling"):
                return time_parametrize(arc_length(waypoints), waypoints, limits,
                                        self.control_dt)
        except RuntimeError as error:
            raise PlanningError(f"timing: {error}") from error

    def _timed_cartesian(self, control_points: np.ndarray, quat: np.ndarray, seed: np.ndarray,
                         limits: TimingLimits, what: str, check_collision: bool,
                         yaw: float = 0.0) -> tuple[TimedPath, np.ndarray]:
        """IK and time scaling along a Cartesian curve; the hand turns by ``yaw`` about the
        world vertical in proportion to arc length (a held cup stays upright)."""
        curve = CartesianPath(control_points)
        s = self._ik_samples(curve)
        quats = np.array([qmult(axangle2quat([0, 0, 1], yaw * f), quat)
                          for f in s / curve.length])
        q = self._ik_path(curve(s), quats, seed, what, check_collision)
        try:
            with self.clock("time_scaling"):
                motion = time_parametrize(s, q[:, :ARM_DOF], limits, self.control_dt,
                                          cartesian=curve)
        except RuntimeError as error:
            raise PlanningError(f"timing: {error} along the {what}") from error
        return motion, q[-1]

    def plan(self, grasp: GraspCandidate, geometry: SceneGeometry, start_qpos: np.ndarray,
             rng: np.random.Generator) -> Plan:
        """The cheapest feasible plan for ``grasp`` over the sampled place poses."""
        s = self.settings
        start = np.asarray(start_qpos, dtype=np.float64)
        # IK restarts draw from a generator of this plan's own, so a plan depends only on the
        # episode and the caller's generator, not on what was planned before.
        self._rng = np.random.default_rng(rng.integers(2**63))
        self.planner.update_point_cloud(self._obstacles(geometry, with_cup=True), radius=0.005)
        errors: list[str] = []
        # The two finger orderings are the same grasp; the wrist may reach only one of them.
        flips = [grasp.rotation, grasp.rotation @ np.diag([-1.0, -1.0, 1.0])]
        best: Plan | None = None
        for rotation in flips:
            quat = mat2quat(rotation)
            pre_pose = np.concatenate([grasp.position - s.pregrasp_distance * rotation[:, 2],
                                       quat])
            try:
                reach = self._reach(start, pre_pose)
                pre_q = np.concatenate([reach[-1], start[ARM_DOF:]])
                self.planner.update_point_cloud(self._obstacles(geometry, with_cup=False),
                                                radius=0.005)
                line = np.linspace(pre_pose[:3], grasp.position, 4)  # a straight line
                approach, grasp_q = self._timed_cartesian(
                    line, quat, pre_q, s.free_limits, "approach to the grasp",
                    check_collision=True)
            except PlanningError as error:
                errors.append(str(error))
                self.planner.update_point_cloud(self._obstacles(geometry, with_cup=True),
                                                radius=0.005)
                continue
            reach_motion = self._timed_joint_path(
                np.vstack([start[:ARM_DOF], reach[:, :ARM_DOF]]), s.free_limits)
            for place_xy in self.place_candidates(geometry, rng):
                try:
                    plan = self._plan_transport(grasp, geometry, quat, grasp_q, place_xy,
                                                [Segment("reach", reach_motion, GRIPPER_OPEN),
                                                 Segment("approach", approach, GRIPPER_OPEN)])
                except PlanningError as error:
                    errors.append(str(error))
                    continue
                if best is None or plan.cost < best.cost:
                    best = plan
            self.planner.update_point_cloud(self._obstacles(geometry, with_cup=True),
                                            radius=0.005)
        if best is None:
            reason = max(set(errors), key=errors.count) if errors else "no plan"
            raise PlanningError(reason)
        return best

    def _plan_transport(self, grasp: GraspCandidate, geometry: SceneGeometry, quat: np.ndarray,
                        grasp_q: np.ndarray, place_xy: np.ndarray,
                        segments: list[Segment]) -> Plan:
        """Transport with the hand's yaw unchanged, else turned by +-30 or +-60 degrees on the
        way (the wrist may run out of range on a long carry with a fixed orientation)."""
        errors = []
        for yaw in np.deg2rad([0.0, 30.0, -30.0, 60.0, -60.0]):
            try:
                return self._plan_transport_yaw(grasp, geometry, quat, grasp_q, place_xy,
                                                segments, float(yaw))
            except PlanningError as error:
                errors.append(error)
                if not str(error).startswith("IK"):
                    break
        raise errors[0]

    def _plan_transport_yaw(self, grasp: GraspCandidate, geometry: SceneGeometry,
                            quat: np.ndarray, grasp_q: np.ndarray, place_xy: np.ndarray,
                            segments: list[Segment], yaw: float) -> Plan:
        s = self.settings
        turn = axangle2mat([0, 0, 1], yaw)
        offset = grasp.position - geometry.cup_position  # TCP relative to the cup's bottom
        place_bottom = np.array([*place_xy, geometry.platform_height + 0.002])
        place = place_bottom + turn @ offset
        carry_z = geometry.platform_height + s.carry_clearance + offset[2]
        lifted = np.array([*grasp.position[:2], max(carry_z, grasp.position[2] + 0.05)])
        above = np.array([*place[:2], lifted[2]])
        start = grasp.position
        control = np.array([start, start + [0, 0, 0.4 * (lifted[2] - start[2])], lifted, above,
                            place + [0, 0, 0.4 * (above[2] - place[2])], place])
        place_quat = qmult(axangle2quat([0, 0, 1], yaw), quat)
        close = hold(grasp_q[:ARM_DOF], s.close_time, self.control_dt)
        if s.carry_path == "joint":
            carry, place_q = self._joint_line_carry(control, quat, place_quat, grasp_q)
            self._check_held_cup_clearance(carry.qpos, grasp_q, offset, geometry)
        else:
            curve = CartesianPath(control)
            samples = np.linspace(0, curve.length, 200)
            turns = [axangle2mat([0, 0, 1], yaw * f) for f in samples / curve.length]
            self._check_cup_clearance(curve(samples) - np.array([t @ offset for t in turns]),
                                      geometry)
            carry, place_q = self._timed_cartesian(control, quat, grasp_q, s.carry_limits,
                                                   "transport", check_collision=False, yaw=yaw)
        release = hold(place_q[:ARM_DOF], s.release_time, self.control_dt)
        approach_dir = turn @ grasp.rotation[:, 2]
        back = place - s.retreat_distance * approach_dir
        retreat_ctrl = np.array([place, place - 0.5 * s.retreat_distance * approach_dir, back,
                                 back + [0, 0, s.retreat_lift]])
        retreat, _ = self._timed_cartesian(retreat_ctrl, place_quat, place_q, s.free_limits,
                                           "retreat", check_collision=False)
        plan = Plan(segments=[*segments, Segment("close", close, GRIPPER_CLOSED),
                              Segment("transport", carry, GRIPPER_CLOSED),
                              Segment("release", release, GRIPPER_OPEN),
                              Segment("retreat", retreat, GRIPPER_OPEN)],
                    grasp_pose=np.concatenate([grasp.position, quat]),
                    place_pose=np.concatenate([place, place_quat]),
                    place_xy=np.asarray(place_xy), carry_peak=carry.peak)
        if plan.num_steps > s.max_steps:
            raise PlanningError(f"too slow: the plan takes {plan.num_steps} control steps, more "
                                f"than {s.max_steps}")
        return plan

    def _joint_line_carry(self, control: np.ndarray, quat: np.ndarray, place_quat: np.ndarray,
                          grasp_q: np.ndarray) -> tuple[TimedPath, np.ndarray]:
        """The transport as a planner without an orientation constraint gives it (the paper's
        cuRobo): straight up from the grasp and straight down onto the place, with the hand's
        orientation fixed, and between them a straight line in joint space, along which the
        hand, and the cup in it, turn and tilt as the joints interpolate."""
        s = self.settings
        lift = self._cartesian_ik(control[:3], quat, grasp_q, "lift")
        above_q = self._ik_near(np.concatenate([control[3], place_quat]), lift[-1])
        if above_q is None:
            raise PlanningError("IK: no solution above the place")
        descent = self._cartesian_ik(control[3:], place_quat, above_q, "descent")
        gap = np.abs(above_q[:ARM_DOF] - lift[-1][:ARM_DOF]).max()
        fractions = np.linspace(0.0, 1.0, max(2, int(np.ceil(gap / s.joint_step))) + 1)[1:-1]
        line = lift[-1] + fractions[:, None] * (above_q - lift[-1])
        waypoints = np.vstack([grasp_q[None], lift, line, descent])[:, :ARM_DOF]
        return self._timed_joint_path(waypoints, s.carry_limits), descent[-1]

    def _ik_samples(self, curve: CartesianPath) -> np.ndarray:
        """Arc lengths of the IK solves along ``curve``: at most ``ik_spacing`` apart."""
        count = max(3, int(np.ceil(curve.length / self.settings.ik_spacing)) + 1)
        return np.linspace(0.0, curve.length, count)

    def _cartesian_ik(self, control_points: np.ndarray, quat: np.ndarray, seed: np.ndarray,
                      what: str) -> np.ndarray:
        """Joint configurations along a Cartesian curve with the hand's orientation fixed."""
        curve = CartesianPath(control_points)
        s = self._ik_samples(curve)
        return self._ik_path(curve(s), np.tile(quat, (len(s), 1)), seed, what,
                             check_collision=False)

    def _check_held_cup_clearance(self, arm_qpos: np.ndarray, grasp_q: np.ndarray,
                                  offset: np.ndarray, geometry: SceneGeometry) -> None:
        """The cup's bottom, carried rigidly by the hand along ``arm_qpos``, clears the
        platform; ``offset`` is the TCP relative to the cup's bottom at the grasp."""
        grasp = self.tcp_pose(grasp_q)
        in_hand = quat2mat(grasp[3:]).T @ offset
        bottoms = []
        for q in arm_qpos:
            pose = self.tcp_pose(np.concatenate([q, grasp_q[ARM_DOF:]]))
            bottoms.append(pose[:3] - quat2mat(pose[3:]) @ in_hand)
        self._check_cup_clearance(np.asarray(bottoms), geometry)

    def _check_cup_clearance(self, bottoms: np.ndarray, geometry: SceneGeometry) -> None:
        """The carried cup's footprint, at the bottom positions ``bottoms`` (N, 3), must not
        cut through the platform's top edge."""
        half = geometry.platform_half_size
        d = np.maximum(np.abs(bottoms[:, :2] - geometry.platform_center) - half, 0.0)
        over_platform = np.linalg.norm(d, axis=1) < geometry.max_radius + 0.005
        below_top = bottoms[:, 2] < geometry.platform_height - 1e-3
        if np.any(over_platform & below_top):
            raise PlanningError("collision: the carried cup would hit the platform's edge")
