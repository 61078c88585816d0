"""The host API that every liquid scheme shares: :class:`LiquidSolver`.

A scheme's solver (``pbf.py``: :class:`~fluid.pbf.PBFFluid`, ``wcsph.py``:
:class:`~fluid.wcsph.WCSPHFluid`) subclasses it with its config class and its pair-loop
layout; everything else lives here or in the parts both schemes use:

* ``configuration*.py``  the validated settings of each scheme;
* ``params.py``      constants derived from the config (kernel coefficients, grid sizes);
* ``particles.py``   per-particle fields and the per-env reduction (impulses, counts);
* ``geometry.py``    cups, obstacles and cup poses on the device; boundary projections;
* ``neighbours.py``  grid keys, counting sort, Verlet candidate lists;
* ``constraints.py`` the kernels and pair terms (density constraint, lambda, XSPH, vorticity);
* ``substep.py``     prediction and neighbour search, shared by every pair layout;
* ``layout_full.py`` / ``layout_half.py`` / ``layout_wcsph*.py``  the loops over the pair sums.

All environments share one set of flat particle fields of size ``num_envs * P`` (particle i
belongs to env ``i // P``), so every env steps in the same few kernel launches.
"""


import math
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
import taichi as ti
from numpy.typing import ArrayLike, NDArray

from ._sph import wall_tables
from ._ti import ensure_taichi
from .cavity import CupCavity
from .configuration import LiquidConfig
from .constraints import PBFConstraints
from .geometry import (
    CupGeometry,
    base_thickness,
    cup_reach,
    profile_capacities,
    substep_pose_matrices,
)
from .neighbours import NeighbourGrid
from .params import SolverParams
from .particles import FROZEN, IN_CUP, INACTIVE, REDUCE_COLUMNS, SPILLED, ParticleFields
from .pose import as_pose_array, quat_to_matrix
from .substep import SubstepLoops

__all__ = ["LiquidSolver"]

# A cup counts as still (for ``sleep_after``) within these of the pose where it came to rest.
SLEEP_DISTANCE = 1e-4  # m
SLEEP_ANGLE = 2e-3  # rad; above float32 quaternion noise
# Host arrays a scheme adds to ``reset`` (``LiquidSolver._reset_begin``); None: none.
ResetExtra = dict[str, NDArray] | None


def _to_numpy(x: Any) -> NDArray[np.float64]:
    """Accept numpy arrays, torch tensors (any device) or sequences."""
    if hasattr(x, "detach") and hasattr(x, "cpu"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


def _per_env(value: float | ArrayLike, n: int, name: str) -> NDArray[np.float64]:
    arr = _to_numpy(value)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ValueError(f"{name} must be a float or an array of shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr.astype(np.float64)


def _cavity_list(cavity: CupCavity | Sequence[CupCavity], n: int,
                 spacing: float) -> list[CupCavity]:
    """One cavity per env, each at least 3 particle spacings in radius."""
    cavities = [cavity] * n if isinstance(cavity, CupCavity) else list(cavity)
    if len(cavities) != n or not all(isinstance(c, CupCavity) for c in cavities):
        raise ValueError(
            "cavity must be a CupCavity or a list of num_envs CupCavity objects "
            f"(num_envs={n}, got {len(cavities)} items)"
        )
    for k, c in enumerate(cavities):
        if c.min_radius / spacing < 3.0:
            raise ValueError(
                f"particle_spacing={spacing} m is too coarse for cavity {k} (min radius "
                f"{c.min_radius} m): need at least 3 particles across the radius, i.e. "
                f"spacing <= {c.min_radius / 3.0:.4g} m"
            )
    return cavities


class LiquidSolver:
    """Batched particle liquid in one cup per environment (subclassed once per scheme).

    Args:
        cavity: a :class:`CupCavity`, or a list of ``num_envs`` cavities (one cup per env).
        num_envs: number of independent environments.
        fill_height: liquid height above the inner floor (m) used by :meth:`reset`, float or
            (num_envs,).
        particle_spacing: rest spacing s (m); None: the config's (0.005 by default).
        device: "cpu" or "cuda".
        cavity_offset: z of the inner floor in the cup body frame (m), float or (num_envs,).
            The body-frame origin is the outer bottom, so this is also the base thickness
            (when it is <= 0 the base is taken as ``wall_thickness`` thick).
        capacity_fill_height: fill height (m) used to size the per-env particle capacity P
            (defaults to ``fill_height``); reset() with a higher fill needs this.
        config: the scheme's settings (its ``config_class``; None: its defaults).
        **overrides: fields of the config to replace, e.g. ``solver_iterations=4``; a name
            the config does not have is a ValueError that lists the valid ones.

    Attributes ``config`` (the validated config), ``params`` (the derived constants),
    ``max_substep_dt`` (the substep cap in force, s) and ``last_num_substeps`` describe the
    solver; ``sleep_after`` may be changed between steps.
    """

    scheme: ClassVar[str] = ""
    config_class: ClassVar[type[LiquidConfig]] = LiquidConfig

    def __init__(
        self,
        cavity: CupCavity | Sequence[CupCavity],
        num_envs: int = 1,
        fill_height: float | ArrayLike = 0.06,
        particle_spacing: float | None = None,
        device: str = "cpu",
        cavity_offset: float | ArrayLike = 0.0,
        *,
        capacity_fill_height: float | ArrayLike | None = None,
        config: LiquidConfig | None = None,
        **overrides: Any,
    ) -> None:
        if "scheme" in overrides:
            raise ValueError(f"{type(self).__name__} is the {self.scheme!r} scheme; choose a "
                             "scheme with fluid.Liquid(..., scheme=...)")
        if particle_spacing is not None:
            overrides["particle_spacing"] = particle_spacing
        cfg = self.config_class.with_overrides(config, **overrides)
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
        self.config = cfg
        self.num_envs = int(num_envs)
        self.spacing = float(cfg.particle_spacing)
        self.cavities = _cavity_list(cavity, self.num_envs, self.spacing)
        self.arch = ensure_taichi(device)
        self.device = device
        self.pair_loops = self._resolve_pair_loops(cfg.pair_loops)
        self.half = self.pair_loops == "half"
        self.max_substep_dt = self._substep_cap()
        self.max_substeps = int(cfg.max_substeps)
        self.sleep_after = None if cfg.sleep_after is None else float(cfg.sleep_after)
        self._size_envs(fill_height, cavity_offset, capacity_fill_height)
        self._build_parts()
        self._init_host_state()

    # ================================================================== scheme hooks
    def _layout(self) -> type[SubstepLoops]:
        """The pair-loop layout that runs this scheme's substeps."""
        raise NotImplementedError(f"{type(self).__name__} names no pair-loop layout")

    def _substep_cap(self) -> float:
        """The longest substep (s) the scheme's time-step rule allows."""
        return float(self.config.max_substep_dt)

    def _reset_begin(self, first: bool) -> ResetExtra:
        """Host copies of the scheme's own per-particle state before a reset."""
        return None

    def _reset_env(self, extra: ResetExtra, e: int, body: NDArray[np.float64],
                   fill: float) -> None:
        """Start env ``e``'s own state for a fill at ``body`` (particles, cup body frame)."""

    def _reset_end(self, extra: ResetExtra, envs: NDArray[np.int64]) -> None:
        """Upload what ``_reset_env`` wrote."""

    def _before_substeps(self, poses: NDArray[np.float64], dt: float) -> None:
        """Called once per integrated step, before its substeps (``poses`` as stored)."""

    def _held_step(self) -> None:
        """Called for a step that ``sleep_after`` holds."""

    def _extra_state(self) -> dict[str, NDArray]:
        return {}

    def _extra_state_shapes(self) -> dict[str, tuple[int, ...]]:
        return {}

    def _load_extra_state(self, arrs: dict[str, NDArray]) -> None:
        """Restore what ``_extra_state`` saved (``arrs`` checked against its shapes)."""

    # ================================================================== construction
    def _resolve_pair_loops(self, pair_loops: str) -> str:
        if pair_loops == "auto":
            pair_loops = "half" if self.arch == ti.cpu else "full"
        if pair_loops == "half" and self.arch != ti.cpu:
            raise ValueError('pair_loops="half" runs on one CPU thread; use "full" or "auto" '
                             f"with device={self.device!r}")
        return pair_loops

    def _size_envs(self, fill_height: float | ArrayLike, cavity_offset: float | ArrayLike,
                   capacity_fill_height: float | ArrayLike | None) -> None:
        E, cavities = self.num_envs, self.cavities
        self.fill_height = _per_env(fill_height, E, "fill_height")
        self._check_fill(self.fill_height, range(E))
        cap_fill = self.fill_height if capacity_fill_height is None else _per_env(
            capacity_fill_height, E, "capacity_fill_height")
        self._check_fill(cap_fill, range(E))
        self.cavity_offset = _per_env(cavity_offset, E, "cavity_offset")
        self.base_thickness = base_thickness(cavities, self.cavity_offset)
        self._reach = cup_reach(cavities, self.cavity_offset)
        self.rest_density = 1000.0  # kg/m^3 (water)
        self.P = max(int(self.config.particle_capacity),
                     max(len(c.lattice_fill(f, self.spacing)) for c, f in zip(cavities, cap_fill)))
        self.N = E * self.P

    def _build_parts(self) -> None:
        E = self.num_envs
        prm = SolverParams.build(self.config, num_envs=E, particles_per_env=self.P,
                                 pair_loops=self.pair_loops, is_cpu=self.arch == ti.cpu,
                                 rest_density=self.rest_density)
        self.params = prm
        self.h = prm.h
        self.particle_mass = prm.particle_mass
        self.vorticity = prm.vorticity
        self.max_boxes = prm.max_boxes
        self._s0, self._g0 = prm.lattice_sum, prm.lattice_grad2
        # Every field is allocated before the first upload (one Taichi field tree).
        self.particles = ParticleFields(prm)
        self.geometry = CupGeometry(prm, *profile_capacities(self.cavities,
                                                             self.config.profile_capacity))
        self.constraints = PBFConstraints(prm, self.particles, self.geometry)
        self.grid = NeighbourGrid(prm, self.particles, self.geometry)
        self.loops: SubstepLoops = self._layout()(prm, self.particles, self.geometry, self.grid,
                                                  self.constraints)
        self.pos, self.vel = self.particles.pos, self.particles.vel
        self.state, self.omega = self.particles.state, self.particles.omega

        self.geometry.upload_cavities(self.cavities, self.cavity_offset, self.base_thickness)
        self.constraints.upload_wall_tables(
            *wall_tables(self.spacing, prm.h, prm.lattice_sum, prm.wall_table_size))
        self.geometry.upload_obstacles(np.zeros((E, 0, 6)), np.full(E, -1e3))  # none yet

    def _init_host_state(self) -> None:
        E = self.num_envs
        self._out = np.zeros((E, REDUCE_COLUMNS), np.float32)  # ParticleFields.reduce
        self._prev_pose: NDArray[np.float32] | None = None
        self._vmax = 0.0
        self._wrench = np.zeros((E, 6), np.float64)
        self._counts = np.zeros((E, 3), np.int64)  # in-cup, spilled(+frozen), active
        self._num_falling = 0  # spilled particles not yet frozen, all envs
        self._still_time = 0.0  # s every cup has stood still (for sleep_after)
        self._still_pose: NDArray[np.float64] | None = None  # where they came to rest
        self.last_num_substeps = 0

    # ================================================================== validation helpers
    def _check_fill(self, fill: NDArray[np.float64], envs: Any) -> None:
        for k, e in enumerate(envs):
            c = self.cavities[e]
            f = float(fill[k])
            if f <= 0.0 or f > c.rim_height - 0.5 * self.spacing:
                raise ValueError(
                    f"fill_height={f} m is invalid for env {e}: must be in (0, "
                    f"{c.rim_height - 0.5 * self.spacing:.4g}] m (rim height {c.rim_height} m "
                    "minus half a particle spacing)"
                )

    def _poses(self, cup_poses: Any, n: int) -> NDArray[np.float64]:
        return as_pose_array(_to_numpy(cup_poses), n)

    # ================================================================== public API
    def set_cavities(self, cavity: CupCavity | Sequence[CupCavity],
                     cavity_offset: float | ArrayLike = 0.0) -> None:
        """Swap in other cups (one per env) without reallocating or recompiling anything.

        The new geometry must fit the capacities reserved at construction (particles per env,
        see ``particle_capacity``; polyline points, see ``profile_capacity``). Call ``reset``
        afterwards: the particles of the old cups are not carried over.
        """
        cavities = _cavity_list(cavity, self.num_envs, self.spacing)
        offsets = _per_env(cavity_offset, self.num_envs, "cavity_offset")
        base = base_thickness(cavities, offsets)
        self.geometry.upload_cavities(cavities, offsets, base)
        self.cavities = cavities
        self.cavity_offset = offsets
        self.base_thickness = base
        self._reach = cup_reach(cavities, offsets)
        self._force_rebuild()

    def reset(
        self,
        cup_poses: Any,
        env_idx: ArrayLike | None = None,
        fill_height: float | ArrayLike | None = None,
    ) -> None:
        """Refill the selected envs to ``fill_height`` at rest in cups at ``cup_poses``."""
        E = self.num_envs
        if env_idx is None:
            envs = np.arange(E)
        else:
            envs = _to_numpy(env_idx).astype(np.int64).reshape(-1)
            if envs.size == 0 or envs.min() < 0 or envs.max() >= E or len(set(envs)) != len(
                    envs):
                raise ValueError(f"env_idx must hold distinct env indices in [0, {E}), got "
                                 f"{envs.tolist()}")
        poses = self._poses(cup_poses, len(envs))
        if fill_height is None:
            fills = self.fill_height[envs]
        else:
            fills = _per_env(fill_height, len(envs), "fill_height")
        self._check_fill(fills, envs)
        pt = self.particles
        first = self._prev_pose is None
        if first:
            if env_idx is not None and len(envs) != E:
                raise ValueError("the first reset() must cover all envs (env_idx=None)")
            self._prev_pose = np.zeros((E, 7), np.float32)
            host = {"pos": np.zeros((self.N, 3), np.float32),
                    "vel": np.zeros((self.N, 3), np.float32),
                    "state": np.zeros(self.N, np.int32), "rest": np.zeros(self.N, np.int32)}
        else:
            host = {"pos": pt.pos.to_numpy(), "vel": pt.vel.to_numpy(),
                    "state": pt.state.to_numpy(), "rest": pt.rest_count.to_numpy()}
        extra = self._reset_begin(first)
        pose32 = poses.astype(np.float32)
        for k, e in enumerate(envs):
            body = self._fill_env(host, int(e), float(fills[k]), pose32[k])
            self._reset_env(extra, int(e), body, float(fills[k]))
            self._prev_pose[e] = pose32[k]
        pt.pos.from_numpy(host["pos"])
        pt.vel.from_numpy(host["vel"])
        pt.state.from_numpy(host["state"])
        pt.rest_count.from_numpy(host["rest"])
        self._reset_end(extra, envs)
        self._force_rebuild(envs)
        pt.reduce(self._out)
        wrench = self._wrench.copy()
        self._collect(None)
        wrench[envs] = 0.0
        self._wrench = wrench
        self._still_pose, self._still_time = None, 0.0  # a refilled liquid starts awake

    def _fill_env(self, host: dict[str, NDArray], e: int, fill: float,
                  pose: NDArray[np.float32]) -> NDArray[np.float64]:
        """Write env ``e``'s resting fill at ``pose`` into the host arrays; return the
        particles' positions in the cup body frame."""
        P = self.P
        local = self.cavities[e].lattice_fill(fill, self.spacing, seed=e)
        if len(local) > P:
            raise ValueError(
                f"fill_height={fill} m needs {len(local)} particles in env {e} but the "
                f"capacity is {P}; pass capacity_fill_height to the constructor"
            )
        local = local.copy()
        local[:, 2] += self.cavity_offset[e]
        rot = quat_to_matrix(pose[3:].astype(np.float64))
        world = local @ rot.T + pose[:3].astype(np.float64)
        pos, vel, state, rest = host["pos"], host["vel"], host["state"], host["rest"]
        sl = slice(e * P, (e + 1) * P)
        pos[sl] = 0.0
        vel[sl] = 0.0
        state[sl] = INACTIVE
        rest[sl] = 0
        pos[e * P: e * P + len(local)] = world
        state[e * P: e * P + len(local)] = IN_CUP
        return local

    def _num_substeps(self, poses: NDArray[np.float64], dt: float) -> int:
        prev = self._prev_pose.astype(np.float64)
        dpos = np.linalg.norm(poses[:, :3] - prev[:, :3], axis=1)
        dots = np.clip(np.abs(np.sum(poses[:, 3:] * prev[:, 3:], axis=1)), 0.0, 1.0)
        angle = 2.0 * np.arccos(dots)
        wall = float(np.max(dpos + angle * self._reach))
        half = 0.5 * self.spacing
        n = max(
            math.ceil(dt / self.max_substep_dt - 1e-9),
            math.ceil(wall / half),  # wall moves < s/2 per substep: no tunnelling
            math.ceil(self._vmax * dt / half),  # CFL on the liquid itself
            1,
        )
        return min(n, self.max_substeps)

    def step(self, cup_poses: Any, dt: float) -> None:
        """Advance ``dt`` seconds while the cup moves from the previous pose to ``cup_poses``."""
        if self._prev_pose is None:
            raise RuntimeError(f"{type(self).__name__}.step() called before reset()")
        dt = float(dt)
        if not math.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be a finite positive number of seconds, got {dt}")
        poses = self._poses(cup_poses, self.num_envs).astype(np.float32).astype(np.float64)
        if self._sleeps(poses, dt):
            self.last_num_substeps = 0
            self._held_step()
            return
        n = self._num_substeps(poses, dt)
        self.last_num_substeps = n
        pose_mats = substep_pose_matrices(self._prev_pose.astype(np.float64), poses, n,
                                          self.max_substeps)
        self._before_substeps(poses, dt)
        self.loops.run_step(pose_mats, n, dt / n, self._out)
        self._collect(dt)
        self._prev_pose = poses.astype(np.float32)

    def _sleeps(self, poses: NDArray[np.float64], dt: float) -> bool:
        """Whether this step is skipped under ``sleep_after``. Stillness is measured from the
        pose each cup had when it came to rest, so a slow creep also wakes the liquid."""
        if self.sleep_after is None:
            return False
        anchor = self._still_pose
        if anchor is not None:
            moved = np.abs(anchor[:, :3] - poses[:, :3]).max()
            dot = np.clip(np.abs(np.sum(anchor[:, 3:] * poses[:, 3:], axis=1)), 0.0, 1.0)
            turned = float((2.0 * np.arccos(dot)).max())
        if (anchor is None or moved > SLEEP_DISTANCE or turned > SLEEP_ANGLE
                or self._num_falling):
            self._still_pose = poses.copy()
            self._still_time = 0.0
            return False
        self._still_time += dt
        return self._still_time > self.sleep_after

    def _force_rebuild(self, envs: Any = None) -> None:
        """Rebuild the candidate lists of ``envs`` (default all) at the next substep.

        Besides keeping the lists valid after positions are overwritten, this makes a run
        resumed from :meth:`state_dict` bit-identical to the original: the neighbour order
        (so the float rounding of every sum) depends on when the lists were last built."""
        self.grid.request_rebuild(envs)

    def _collect(self, duration: float | None) -> None:
        """Host copies of the last reduction (``ParticleFields.reduce``)."""
        out = self._out.astype(np.float64)
        if duration is not None and duration > 0:
            # Force/torque ON THE CUP = minus the impulse the cup gave the liquid, per second.
            self._wrench = -out[:, :6] / duration
        else:
            self._wrench = np.zeros((self.num_envs, 6))
        self._vmax = float(out[:, 6].max()) if len(out) else 0.0
        self._counts = out[:, 7:10].round().astype(np.int64)
        self._num_falling = int(out[:, 10].sum().round())

    def positions(self) -> NDArray[np.float32]:
        """(num_envs, P, 3) world positions (m); inactive slots are NaN."""
        pos = self.particles.pos.to_numpy().reshape(self.num_envs, self.P, 3)
        st = self.particles.state.to_numpy().reshape(self.num_envs, self.P)
        pos[st == INACTIVE] = np.nan
        return pos

    def velocities(self) -> NDArray[np.float32]:
        """(num_envs, P, 3) world velocities (m/s); inactive slots are NaN."""
        vel = self.particles.vel.to_numpy().reshape(self.num_envs, self.P, 3)
        st = self.particles.state.to_numpy().reshape(self.num_envs, self.P)
        vel[st == INACTIVE] = np.nan
        return vel

    def particle_volumes(self) -> NDArray[np.float64]:
        """(num_envs, P) volumes m_i / rho_i (m^3) the particles stand for; inactive slots are
        NaN.  An incompressible scheme's particle keeps its rest volume s^3."""
        st = self.particle_states()
        return np.where(st == INACTIVE, np.nan, self.spacing**3)

    def particle_states(self) -> NDArray[np.int32]:
        """(num_envs, P) ints: 0 inactive, 1 in cup, 2 spilled, 3 spilled and frozen."""
        return self.particles.state.to_numpy().reshape(self.num_envs, self.P)

    def num_active(self) -> NDArray[np.int64]:
        return self._counts[:, 2].copy()

    def spilled_fraction(self) -> NDArray[np.float64]:
        act = np.maximum(self._counts[:, 2], 1)
        return self._counts[:, 1] / act

    def cup_wrench(self) -> NDArray[np.float64]:
        """(num_envs, 6) force (N) and torque (N m, about the cup body origin, world axes) that
        the liquid exerted on the cup, averaged over the last step (includes the liquid weight)."""
        return self._wrench.copy()

    def liquid_mass(self) -> NDArray[np.float64]:
        """(num_envs,) mass (kg) of the liquid still in the cup."""
        return self._counts[:, 0] * self.particle_mass

    def set_obstacles(self, boxes: Any, floor_height: float | ArrayLike = 0.0) -> None:
        """World axis-aligned boxes (num_envs, K, 6): centre xyz + half extents xyz (m)."""
        E = self.num_envs
        b = _to_numpy(boxes)
        if b.size == 0:
            b = np.zeros((E, 0, 6))
        if b.ndim != 3 or b.shape[0] != E or b.shape[2] != 6:
            raise ValueError(f"boxes must have shape ({E}, K, 6), got {b.shape}")
        if b.shape[1] > self.max_boxes:
            raise ValueError(f"at most max_boxes={self.max_boxes} boxes per env, got "
                             f"{b.shape[1]}")
        if not np.all(np.isfinite(b)) or np.any(b[:, :, 3:] < 0):
            raise ValueError("boxes must be finite with non-negative half extents")
        self.geometry.upload_obstacles(b, _per_env(floor_height, E, "floor_height"))

    def state_dict(self) -> dict[str, NDArray]:
        if self._prev_pose is None:
            raise RuntimeError("state_dict() called before reset()")
        self._force_rebuild()  # so that resuming from this state matches going on from here
        pt = self.particles
        st = pt.state.to_numpy()
        E, P = self.num_envs, self.P
        state = {
            "positions": pt.pos.to_numpy().reshape(E, P, 3),
            "velocities": pt.vel.to_numpy().reshape(E, P, 3),
            "active": (st != INACTIVE).reshape(E, P),
            "spilled": ((st == SPILLED) | (st == FROZEN)).reshape(E, P),
            "frozen": (st == FROZEN).reshape(E, P),
            "rest_steps": pt.rest_count.to_numpy().astype(np.int32).reshape(E, P),
            "prev_pose": self._prev_pose.copy(),
            "max_speed": np.array([self._vmax], np.float32),
            "wrench": self._wrench.astype(np.float32),
            "still_time": np.array([self._still_time], np.float32),
            "still_pose": (self._prev_pose if self._still_pose is None
                           else self._still_pose).astype(np.float32),
        }
        state |= self._extra_state()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        E, P = self.num_envs, self.P
        shapes = {"positions": (E, P, 3), "velocities": (E, P, 3), "active": (E, P),
                  "spilled": (E, P), "frozen": (E, P), "rest_steps": (E, P),
                  "prev_pose": (E, 7), "max_speed": (1,), "wrench": (E, 6),
                  "still_time": (1,), "still_pose": (E, 7)}
        shapes |= self._extra_state_shapes()
        arrs: dict[str, NDArray] = {}
        for k, shp in shapes.items():
            if k not in state:
                raise ValueError(f"state dict is missing {k!r}; expected keys {sorted(shapes)}")
            raw = state[k]
            if hasattr(raw, "detach"):
                raw = raw.detach().cpu().numpy()
            a = np.asarray(raw)
            if k in ("active", "spilled", "frozen"):
                a = a.astype(bool)
            if a.shape != shp:
                raise ValueError(f"state[{k!r}] must have shape {shp}, got {a.shape}")
            arrs[k] = a
        st = np.where(arrs["active"], IN_CUP, INACTIVE)
        st = np.where(arrs["active"] & arrs["spilled"], SPILLED, st)
        st = np.where(arrs["active"] & arrs["frozen"], FROZEN, st).astype(np.int32)
        pt = self.particles
        pt.pos.from_numpy(arrs["positions"].astype(np.float32).reshape(-1, 3))
        pt.vel.from_numpy(arrs["velocities"].astype(np.float32).reshape(-1, 3))
        pt.state.from_numpy(st.reshape(-1))
        pt.rest_count.from_numpy(arrs["rest_steps"].astype(np.int32).reshape(-1))
        self._load_extra_state(arrs)
        self._prev_pose = arrs["prev_pose"].astype(np.float32)
        self._force_rebuild()
        pt.reduce(self._out)
        self._collect(None)
        self._vmax = float(np.float32(arrs["max_speed"][0]))
        self._wrench = arrs["wrench"].astype(np.float64)
        self._still_time = float(np.asarray(state["still_time"]).reshape(-1)[0])
        self._still_pose = np.asarray(state["still_pose"], np.float64).reshape(E, 7)
