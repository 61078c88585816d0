"""Adapter between the task and the standalone ``fluid`` library.

The task owns one ``fluid.Liquid`` solver for the env's lifetime: Taichi compiles its kernels per
instance (seconds on a CPU), so a scene rebuild swaps the cups in with ``set_cavities``
instead of building a new solver. Capacities are sized for the largest cup any split can
draw, at the highest fill level.

``CupLiquid`` also does the liquid's part of the task's hooks: it steps with the cup and pushes
the cup back with the sloshing force (``step_with_cup``, ``apply_sloshing_wrench``), draws the
particles into camera pictures (``draw``), and packs its state into the env's state dicts
(``state_per_env``, ``load_state_per_env``).
"""

from __future__ import annotations

from functools import lru_cache
from typing import TYPE_CHECKING

import cv2
import numpy as np
import sapien
import torch
from transforms3d.euler import euler2quat

import fluid
from fmb_tasks.assets.cups import CupAsset, build_cup_asset
from fmb_tasks.splits import FILL_FRACTION_RANGE, EpisodeConfig, cup_instances

if TYPE_CHECKING:
    from mani_skill.sensors.camera import Camera
    from mani_skill.utils.structs.actor import Actor

    from fmb_tasks.envs.scene_builder import CupTransportSceneBuilder

GRAVITY = np.array([0.0, 0.0, -9.81])
# Low-pass time constant for the sloshing force fed back to the cup. Unfiltered, the noise of a
# per-physics-step acceleration estimate (contact jitter in the grasp, +-30 m/s^2) times the
# liquid's mass reached 7 N and made the grasp slip; 30 ms keeps the ~3-4 Hz first slosh mode.
SLOSH_FILTER_TAU = 0.03  # s


def check_liquid_kwargs(scheme: str, particle_spacing: float) -> None:
    """Raise ValueError for a liquid scheme or particle spacing the task cannot run."""
    if scheme not in fluid.SCHEMES:
        raise ValueError(f"unknown liquid_scheme {scheme!r}; valid: {list(fluid.SCHEMES)}")
    if particle_spacing <= 0:
        raise ValueError(f"particle_spacing must be a positive length in m, got "
                         f"{particle_spacing}")


def cavity_of(asset: CupAsset) -> fluid.CupCavity:
    return fluid.CupCavity.from_profile(asset.cavity_radii, asset.cavity_heights,
                                        wall_thickness=asset.params.wall_thickness)


@lru_cache(maxsize=1)
def _every_cup() -> tuple[CupAsset, ...]:
    """Every cup any split can draw, built once per process."""
    return tuple(build_cup_asset(params) for distribution in ("train", "ood")
                 for _, params in cup_instances(distribution))


@lru_cache(maxsize=8)
def _capacities(spacing: float) -> tuple[int, int]:
    """Particles per env and profile points needed by the largest cup of every split."""
    particles, points = 0, 0
    for asset in _every_cup():
        cavity = cavity_of(asset)
        fill = FILL_FRACTION_RANGE[1] * float(asset.cavity_heights[-1])
        try:
            count = len(cavity.lattice_fill(fill, spacing))
        except ValueError:
            # At a coarse spacing the wall margins eat volume and this cup cannot hold the
            # highest fill; an episode with it raises at reset, so size for the rest.
            count = 0
        particles = max(particles, count)
        points = max(points, len(cavity.inner_polyline()))
    return particles, points


class CupLiquid:
    """The liquid of every sub-scene, stepped at each physics step from the cup poses."""

    #: State of the coupling beside the solver's, per env: the rigid reference's pose history
    #: (3 steps x xyz, oldest first), the low-pass filtered sloshing force and torque, and
    #: whether the liquid's force is known yet (not between a reset and the first step).
    COUPLING_STATE_KEYS = ("rigid_com_history", "slosh_wrench", "liquid_force_known")
    #: What a loaded env takes for a key that its file lacks (files older than the key): no pose
    #: history (no rigid acceleration until two steps are seen) and a known force. The filter
    #: keeps its state.
    COUPLING_STATE_IF_MISSING = {"rigid_com_history": np.nan, "liquid_force_known": True}

    def __init__(self, num_envs: int, particle_spacing: float, device: str,
                 sleep_after: float | None = None,
                 scheme: str = fluid.DEFAULT_SCHEME) -> None:
        particles, points = _capacities(particle_spacing)
        largest = max(_every_cup(), key=lambda a: a.cavity_volume)
        self.sim = fluid.Liquid(
            cavity_of(largest), num_envs=num_envs,
            fill_height=0.5 * float(largest.cavity_heights[-1]),
            particle_spacing=particle_spacing, device=device,
            cavity_offset=largest.cavity_floor_z,
            particle_capacity=particles, profile_capacity=points, sleep_after=sleep_after,
            scheme=scheme)
        self.num_envs = num_envs
        self.particle_spacing = particle_spacing
        self._slosh = np.zeros((num_envs, 3))
        # The rigid cylinder's centre (world) at the last three steps' poses, newest last: the
        # rigid reference is differentiated from the poses the liquid was stepped with.
        self._rigid_com_history = np.zeros((3, num_envs, 3))
        # False from a reset until the liquid has been stepped: its force is not computed yet.
        self._liquid_force_known = np.zeros(num_envs, bool)

    def load(self, assets: list[CupAsset], platform_boxes: np.ndarray,
             rigid_liquid_masses: list[float], rigid_fill_heights: list[float]) -> None:
        """New cups and platforms after a scene rebuild. ``platform_boxes``: (E, 6);
        ``rigid_liquid_masses``: the liquid mass each cup body was built to carry (kg), as a
        solid cylinder filled to ``rigid_fill_heights`` (m above the inner floor)."""
        self.assets = assets
        self.rigid_liquid_mass = np.asarray(rigid_liquid_masses, dtype=np.float64)[:, None]
        # Where the rigid model puts that mass: the cylinder's centre, in the cup frame.
        self.rigid_liquid_com = np.array(
            [[0.0, 0.0, a.cavity_floor_z + 0.5 * f] for a, f in zip(assets, rigid_fill_heights)])
        self._slosh_torque = np.zeros((len(assets), 3))
        self.sim.set_cavities([cavity_of(a) for a in assets],
                              np.array([a.cavity_floor_z for a in assets]))
        # Spilled liquid lands on the table top (z = 0) or on the platform.
        self.sim.set_obstacles(platform_boxes[:, None, :], floor_height=0.0)

    def load_scene(self, configs: list[EpisodeConfig], scene: CupTransportSceneBuilder) -> None:
        """``load`` the cups and platforms that ``scene`` has just built for ``configs``."""
        boxes = np.array([[*c.platform_center_xy, c.platform_height / 2, c.platform_half_size,
                           c.platform_half_size, c.platform_height / 2] for c in configs])
        self.load(scene.cup_assets, boxes, scene.liquid_masses, scene.fill_heights)

    def reset(self, cup_poses: np.ndarray, env_idx: list[int], fills: np.ndarray) -> None:
        full = len(env_idx) == self.num_envs
        self._slosh[env_idx] = 0.0
        self._slosh_torque[env_idx] = 0.0
        self._rigid_com_history[:, env_idx] = self._rigid_com(
            np.asarray(cup_poses, np.float64), env_idx)[None]
        self._liquid_force_known[env_idx] = False
        self.sim.reset(cup_poses, env_idx=None if full else env_idx, fill_height=fills)

    def reset_episodes(self, configs: list[EpisodeConfig], env_idx: list[int],
                       fills: list[float]) -> None:
        """``reset`` the envs ``env_idx`` to their configs (one each, in order), the liquid
        filled to ``fills`` (m above each inner floor)."""
        # Initial cup poses straight from the configs: on the GPU backend the new poses
        # are not readable from the simulator until the next fetch.
        poses = np.array([[*c.cup_xy, 0.0, *euler2quat(0, 0, c.cup_yaw)] for c in configs])
        self.reset(poses, env_idx, np.array(fills))

    def step(self, cup_poses: np.ndarray, dt: float) -> None:
        self.sim.step(cup_poses, dt)
        history = np.roll(self._rigid_com_history, -1, axis=0)
        history[-1] = self._rigid_com(np.asarray(cup_poses, np.float64))
        self._rigid_com_history = history
        self._liquid_force_known[:] = True

    def step_with_cup(self, cup: Actor, dt: float, device: torch.device) -> torch.Tensor:
        """Step the liquid with the cup's current poses; returns the spilled fraction per env."""
        self.step(cup.pose.raw_pose.cpu().numpy(), dt)
        return torch.as_tensor(self.spilled_fraction(), dtype=torch.float32, device=device)

    def _rigid_com(self, cup_poses: np.ndarray, env_idx: list[int] | None = None) -> np.ndarray:
        """World position (E, 3) of the rigid liquid cylinder's centre at ``cup_poses``."""
        local = self.rigid_liquid_com if env_idx is None else self.rigid_liquid_com[env_idx]
        return cup_poses[:, :3] + np.einsum("eij,ej->ei",
                                            fluid.quat_to_matrix(cup_poses[:, 3:]), local)

    def rigid_acceleration(self, dt: float) -> np.ndarray:
        """(E, 3) acceleration (m/s^2) of the rigid liquid cylinder's centre over the last step,
        the second difference of the poses the liquid was stepped with."""
        newest, middle, oldest = self._rigid_com_history[::-1]
        # NaN marks poses not yet seen after a state load: no acceleration across them.
        return np.nan_to_num((newest - 2.0 * middle + oldest) / dt**2)

    def sloshing_wrench(self, cup_poses: np.ndarray, body_com: np.ndarray,
                        dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Force and torque (E, 3 each, world frame, torque about the body's centre of mass
        ``body_com`` (E, 3)) of the liquid on the cup beyond what the rigid model applies.

        The cup body carries the liquid's mass as a rigid cylinder, so PhysX already applies
        the weight and the inertia of a liquid moving rigidly with the cup: the force
        F_rigid = -m (a - g) at the cylinder's centre l. Only the remainder, the sloshing, is
        applied: F_fluid - F_rigid, and the fluid's torque about the centre of mass c minus
        (l - c) x F_rigid. In a tilted cup at rest this is (l_liquid - l) x m g: the liquid's
        centre moving downhill tips the cup further. The rigid cylinder's own rotational
        inertia (I alpha + w x I w, ~1e-3 N m at these sizes) is left in the rigid model.
        Both are low-pass filtered with SLOSH_FILTER_TAU. Between a reset and the liquid's
        first step its force is not known yet (the solver reports zero), so nothing is added:
        zero minus the rigid weight would push the cup up by a quarter of the liquid's weight.

        The acceleration a is that of l along the poses the liquid was stepped with, so the
        reference and the liquid's force answer the same motion. A grasped body's PhysX
        velocity is not its pose rate (the contact solver's bias velocity), and differencing
        it puts a jolt into the reference at a release that the liquid never saw.
        """
        wrench = self.sim.cup_wrench()  # force, and torque about the cup frame's origin
        if not np.all(np.isfinite(wrench)):
            # Fed to PhysX it would turn the cup's pose to NaN a step later, far from the cause.
            raise FloatingPointError(f"the liquid's force on the cup is not finite (envs "
                                     f"{np.flatnonzero(~np.isfinite(wrench).all(1)).tolist()})")
        # The rigid body keeps the mass it was built with, spilled or not; subtract exactly what
        # PhysX applies for it.
        rigid_force = -self.rigid_liquid_mass * (self.rigid_acceleration(dt) - GRAVITY)
        raw_force = wrench[:, :3] - rigid_force
        origin = cup_poses[:, :3]
        rigid_com = self._rigid_com(cup_poses)
        raw_torque = (wrench[:, 3:] - np.cross(body_com - origin, wrench[:, :3])
                      - np.cross(rigid_com - body_com, rigid_force))
        unknown = ~self._liquid_force_known
        raw_force[unknown] = 0.0
        raw_torque[unknown] = 0.0
        gain = dt / (SLOSH_FILTER_TAU + dt)
        self._slosh += gain * (raw_force - self._slosh)
        self._slosh_torque += gain * (raw_torque - self._slosh_torque)
        return self._slosh.copy(), self._slosh_torque.copy()

    def apply_sloshing_wrench(self, cup: Actor, dt: float) -> None:
        """Add ``sloshing_wrench`` to the cup's rigid body (CPU backend: one sub-scene)."""
        body = cup._objs[0].find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
        pose = cup.pose.raw_pose.cpu().numpy().astype(np.float64)
        com = (body.entity_pose * body.cmass_local_pose).p
        force, torque = self.sloshing_wrench(pose, np.asarray(com, np.float64)[None], dt)
        body.add_force_torque(force[0].tolist(), torque[0].tolist())

    def spilled_fraction(self) -> np.ndarray:
        return self.sim.spilled_fraction()

    def positions(self) -> np.ndarray:
        return self.sim.positions()

    def draw(self, images: torch.Tensor, depth_mm: torch.Tensor,
             params: dict[str, torch.Tensor]) -> torch.Tensor:
        """Project the particles into a camera image with a depth test against the scene, so
        liquid behind an opaque wall stays hidden and liquid seen over the rim or spilled shows.

        ``images`` (E, H, W, 3) uint8, ``depth_mm`` (E, H, W, 1) in millimetres (ManiSkill's
        convention), ``params`` the camera's ``get_params()`` (OpenCV extrinsics/intrinsics).
        """
        depth = depth_mm.cpu().numpy()[..., 0].astype(np.float64) / 1000.0
        out = images.cpu().numpy().copy()
        positions = self.positions()
        height, width = depth.shape[1:]
        for env in range(out.shape[0]):
            points = positions[env][~np.isnan(positions[env, :, 0])]
            extrinsic = params["extrinsic_cv"][env].cpu().numpy()
            intrinsic = params["intrinsic_cv"][env].cpu().numpy()
            cam = points @ extrinsic[:3, :3].T + extrinsic[:3, 3]
            cam = cam[cam[:, 2] > 1e-3]
            if not len(cam):
                continue
            uv = (cam @ intrinsic.T)[:, :2] / cam[:, 2:3]
            u, v, z = uv[:, 0].astype(int), uv[:, 1].astype(int), cam[:, 2]
            inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
            u, v, z = u[inside], v[inside], z[inside]
            # Depth 0 means "nothing rendered there" (sky): nothing occludes the particle.
            scene_depth = depth[env, v, u]
            visible = (scene_depth == 0) | (z <= scene_depth + 0.5 * self.particle_spacing)
            if not visible.any():
                continue
            radius = max(1, int(round(intrinsic[0, 0] * 0.5 * self.particle_spacing /
                                      float(np.median(z[visible])))))
            layer = out[env].copy()
            for x, y in zip(u[visible], v[visible]):
                cv2.circle(layer, (int(x), int(y)), radius, (60, 140, 235), -1)
            out[env] = cv2.addWeighted(layer, 0.8, out[env], 0.2, 0)
        return torch.as_tensor(out, device=images.device)

    def draw_on_camera(self, images: torch.Tensor, camera: Camera) -> torch.Tensor:
        """``draw`` into ``images`` that ``camera`` rendered, depth-tested with its own depth."""
        depth = camera.get_obs(rgb=False, depth=True, position=False,
                               segmentation=False)["depth"]
        return self.draw(images, depth, camera.get_params())

    def draw_on_sensors(self, data: dict, sensors: dict[str, Camera]) -> None:
        """``draw`` into every RGB picture of a sensor data dict that has depth beside it."""
        for name, images in data.items():
            if "rgb" in images and "depth" in images:
                images["rgb"] = self.draw(images["rgb"], images["depth"],
                                          sensors[name].get_params())

    def state_dict(self) -> dict[str, np.ndarray]:
        """The solver's state plus the coupling's (``COUPLING_STATE_KEYS``, (E, D) each), so a
        loaded state applies the same sloshing force as the run that saved it."""
        state = dict(self.sim.state_dict())
        state["rigid_com_history"] = (self._rigid_com_history.transpose(1, 0, 2)
                                      .reshape(self.num_envs, 9).copy())
        state["slosh_wrench"] = np.concatenate([self._slosh, self._slosh_torque], axis=1)
        state["liquid_force_known"] = self._liquid_force_known[:, None].copy()
        return state

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        """Load ``state_dict()``'s output. Coupling keys it lacks (older trajectory files) are
        taken as ``COUPLING_STATE_IF_MISSING`` says."""
        self.sim.load_state_dict({k: v for k, v in state.items()
                                  if k not in self.COUPLING_STATE_KEYS})
        missing = self.COUPLING_STATE_IF_MISSING
        history = np.asarray(state.get("rigid_com_history", np.full((self.num_envs, 9),
                                                                    missing["rigid_com_history"])),
                             np.float64)
        self._rigid_com_history = history.reshape(self.num_envs, 3, 3).transpose(1, 0, 2).copy()
        if "slosh_wrench" in state:
            wrench = np.asarray(state["slosh_wrench"], np.float64).reshape(self.num_envs, 6)
            self._slosh, self._slosh_torque = wrench[:, :3].copy(), wrench[:, 3:].copy()
        known = state.get("liquid_force_known", np.full(self.num_envs,
                                                        missing["liquid_force_known"]))
        self._liquid_force_known = np.asarray(known).reshape(self.num_envs).astype(bool)

    def state_per_env(self, device: torch.device) -> dict[str, torch.Tensor]:
        """The liquid's state as (num_envs, D) tensors, compact enough to record every step:
        positions in float32, velocities in float16, flags as uint8. Per-solver scalars
        (the CFL speed) are repeated for each env."""
        out = {}
        for key, value in self.state_dict().items():
            value = np.asarray(value)
            if value.shape[0] != self.num_envs:
                value = np.broadcast_to(value.reshape(1, -1), (self.num_envs, value.size))
            per_env = value.reshape(self.num_envs, -1)
            if key == "velocities":
                per_env = per_env.astype(np.float16)
            elif per_env.dtype == np.bool_:
                per_env = per_env.astype(np.uint8)
            out[key] = torch.as_tensor(np.ascontiguousarray(per_env), device=device)
        # Recorders store the liquid every few steps and zeros with stored == 0 in between.
        out["stored"] = torch.ones((self.num_envs, 1), dtype=torch.uint8, device=device)
        return out

    def load_state_per_env(self, saved: dict, env_idx: torch.Tensor | None) -> None:
        """Load ``state_per_env()``'s output into the rows ``env_idx`` (all when None)."""
        rows = slice(None) if env_idx is None else env_idx.cpu().numpy()
        merged = {}
        stored = saved.get("stored")
        if stored is not None and not np.asarray(torch.as_tensor(stored).cpu()).any():
            return  # a step between the recorder's liquid keyframes: the liquid runs on
        for key, template in self.state_dict().items():
            template = np.asarray(template)
            if key not in saved:
                template = template.copy()
                if key in self.COUPLING_STATE_IF_MISSING:
                    # The loaded rows' poses are not this env's: they get no history.
                    template.reshape(self.num_envs, -1)[rows] = \
                        self.COUPLING_STATE_IF_MISSING[key]
                merged[key] = template
                continue
            value = np.asarray(torch.as_tensor(saved[key]).cpu())
            if template.shape[0] != self.num_envs:  # solver-wide scalar, repeated per env
                merged[key] = value.reshape(-1, template.size).max(0).astype(template.dtype)
                continue
            per_env = template.reshape(self.num_envs, -1).copy()
            per_env[rows] = value.reshape(per_env[rows].shape)
            merged[key] = per_env.reshape(template.shape).astype(template.dtype)
        self.load_state_dict(merged)
