"""Batched Position Based Fluids (Macklin & Mueller 2013) inside moving cups: the host API.

:class:`PBFFluid` validates the arguments, owns the solver's parts and moves data between numpy
and Taichi; the solver itself is split by job:

* ``params.py``      constants derived from the arguments (kernel coefficients, grid sizes);
* ``particles.py``   per-particle fields and the per-env reduction (impulses, counts);
* ``geometry.py``    cups, obstacles and cup poses on the device; boundary projections;
* ``neighbours.py``  grid keys, counting sort, Verlet candidate lists;
* ``constraints.py`` the PBF terms (density constraint, lambda, Delta p, XSPH, vorticity);
* ``substep.py``     prediction and neighbour search, shared by both pair layouts;
* ``layout_full.py`` / ``layout_half.py``  the two ways to loop over the neighbour sums.

All environments share one set of flat particle fields of size ``num_envs * P`` (particle i
belongs to env ``i // P``), so every env steps in the same few kernel launches.
"""


import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import taichi as ti
from numpy.typing import ArrayLike, NDArray

from ._sph import wall_tables
from ._ti import ensure_taichi
from .cavity import CupCavity
from .constraints import PBFConstraints
from .geometry import (
    CupGeometry,
    base_thickness,
    cup_reach,
    profile_capacities,
    substep_pose_matrices,
)
from .layout_full import FullPairLoops
from .layout_half import HalfPairLoops
from .layout_wcsph import WcsphPairLoops
from .neighbours import NeighbourGrid
from .params import GRAVITY, SolverParams
from .particles import FROZEN, IN_CUP, INACTIVE, REDUCE_COLUMNS, SPILLED, ParticleFields
from .pose import as_pose_array, quat_to_matrix
from .substep import SubstepLoops

__all__ = ["PBFFluid"]

# A cup counts as still (for ``sleep_after``) within these of the pose where it came to rest.
SLEEP_DISTANCE = 1e-4  # m
SLEEP_ANGLE = 2e-3  # rad; above float32 quaternion noise
PAIR_LOOPS = ("auto", "half", "full")
SCHEMES = ("pbf", "wcsph")
DENSITY_MODES = ("continuity", "summation")
# Monaghan's alpha per WCSPH density mode: summation's surface layer needs more to settle.
DEFAULT_ARTIFICIAL_VISCOSITY = {"continuity": 0.02, "summation": 0.04}
# XSPH per substep: PBF needs it against its projection jitter; WCSPH's artificial viscosity
# does that job, and XSPH at its ~4x more substeps would double the slosh damping.
DEFAULT_XSPH = {"pbf": 0.01, "wcsph": 0.0}
# Kernel radius h / spacing per scheme. WCSPH's slosh damping is the particle disorder's
# shear dissipation, which a wider kernel smooths: 2.4 brings the first mode's damping ratio in
# a 3.5 / 7 cm cylinder from 0.054 to 0.047, at more pairs per particle; 2.8 boils over
# (``docs/liquid.md``). PBF's kernel stays at Macklin & Mueller's 2.
DEFAULT_SMOOTHING_RATIO = {"pbf": 2.0, "wcsph": 2.4}
DEFAULT_DENSITY_DIFFUSION = 0.1  # delta of "continuity", times the kernel radius
WATER_VISCOSITY = 1.0e-6  # m^2/s, kinematic, water at 20 C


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


class PBFFluid:
    """Batched PBF liquid in one cup per environment.

    Args:
        cavity: a :class:`CupCavity`, or a list of ``num_envs`` cavities (one cup per env).
        num_envs: number of independent environments.
        fill_height: liquid height above the inner floor (m) used by :meth:`reset`.
        particle_spacing: rest spacing s (m); particle mass = 1000 kg/m^3 * s^3.
        device: "cpu" or "cuda".
        cavity_offset: z of the inner floor in the cup body frame (m), float or (num_envs,).
            The body-frame origin is the outer bottom, so this is also the base thickness
            (when it is <= 0 the base is taken as ``wall_thickness`` thick).
        solver_iterations: PBF Jacobi iterations per substep.
        scheme: "pbf" (default): Macklin & Mueller's position-based fluid. "wcsph": weakly
            compressible SPH, the pressure a force from p = rho_0 c^2 (rho / rho_0 - 1)
            (``layout_wcsph.py``), about 2x the cost at c = 5 m/s, with far less numerical
            slosh damping (``docs/liquid.md``); CPU ("half" pair loops) only. Its substep is
            also capped by the acoustic CFL condition 0.4 h / c.
        sound_speed: c (m/s) of the "wcsph" equation of state; the hydrostatic compression at
            depth d is g d / c^2 (2.7% at 7 cm for the default 5 m/s).
        viscosity: the liquid's kinematic viscosity nu (m^2/s; default water's, 1e-6). The
            "wcsph" scheme applies it as Morris et al.'s (1997) laminar term,
            a_i = 2 nu sum_j (m_j / rho_j) (x_ij . grad W_ij) / (|x_ij|^2 + eta^2) v_ij, with a
            free-slip wall, and caps its substep at 0.125 (h / 2)^2 / nu. At the default
            spacing water's nu is far below the numerical dissipation (``artificial_viscosity``
            adds about 1e-4 m^2/s). The term is consistent in the bulk only: within a kernel
            radius of a wall or the surface the cut kernel misstates it, so more viscous
            liquids are not yet quantitative (``docs/liquid.md``). "pbf" has no physical
            viscosity (its XSPH is numerical) and takes water's value only.
        artificial_viscosity: Monaghan's alpha of the "wcsph" scheme: a numerical stabiliser,
            not the liquid's viscosity (the kinematic viscosity it adds is about alpha c h / 10,
            h the kernel radius). None: 0.02 with density_mode "continuity", 0.04 with
            "summation" (whose liquid does not settle below ~0.03).
        density_mode: how each particle's density is found. "continuity" ("wcsph" only; the
            default with it): integrated from the velocity divergence with delta-SPH density
            diffusion (``layout_wcsph.py``), so the surface keeps rest density and the liquid
            below it its hydrostatic head. "summation" (the default with "pbf"): the kernel
            sum over the neighbours, which falls short within a kernel radius of the free
            surface, so under WCSPH that layer carries no pressure and holds liquid back at
            a lip (``docs/liquid.md``).
        density_diffusion: delta of the "continuity" density diffusion (dimensionless; None:
            0.1). It multiplies the kernel radius h, twice the smoothing length that the
            delta-SPH papers multiply, so 0.1 here is their 0.2. Only with "continuity".
        max_substep_dt: cap on the substep (s); keeps gravity compression per substep small.
        smoothing_ratio: kernel radius h / s; None: 2 with scheme "pbf", 2.4 with "wcsph"
            (``DEFAULT_SMOOTHING_RATIO``).
        xsph_viscosity: XSPH coefficient c (dimensionless, weights normalised to sum ~1);
            None: 0.01 with scheme "pbf", 0 with "wcsph" (``DEFAULT_XSPH``).
        vorticity_epsilon: vorticity confinement strength (m/s), 0 = off (default). Each
            liquid particle is accelerated by epsilon * (N x omega), omega the SPH curl of the
            velocity and N the unit gradient of |omega| (Macklin & Mueller 2013, eq. 15-16),
            which returns rotation lost to XSPH and the solver's damping. Off by default: the
            task's transports are slow and the term adds energy; one extra neighbour loop.
        relaxation: constraint-force-mixing epsilon as a fraction of the rest-lattice
            sum |grad C|^2 (scale free, so the same value works at any spacing).
        scorr_k, scorr_dq, scorr_n: tensile-instability term of Macklin & Mueller, scaled by the
            rest-lattice lambda scale (see module docs); dq is a fraction of h.
        capacity_fill_height: fill height used to size the per-env particle capacity P
            (defaults to ``fill_height``); reset() with a higher fill needs this.
        max_substeps: upper bound on substeps per :meth:`step`. The substep caps above
            (``max_substep_dt``, and for "wcsph" the acoustic and viscous limits) hold only
            for steps up to max_substeps times the capped substep; a longer step is split
            into max_substeps substeps whatever their length.
        rest_speed, rest_substeps: spilled particles slower than ``rest_speed`` (m/s) for
            ``rest_substeps`` consecutive substeps are frozen.
        max_boxes: capacity of obstacle boxes per env.
        particle_capacity, profile_capacity: particles per env and inner-profile points to
            reserve, so :meth:`set_cavities` can later swap in bigger cups without
            reallocating fields (which would recompile every kernel).
        pair_loops: how the neighbour sums run. "half" (CPU only): one thread walks the
            particles in order and evaluates each pair once, adding its term to both particles
            (the sums are symmetric or antisymmetric in i, j), so no loop is handed to the
            thread pool.  "full": every particle sums over all its neighbours in parallel
            loops, each pair evaluated twice (the GPU way).  "auto" (default) picks "half" on
            CPU and "full" on CUDA.  Both give the same physics up to float rounding.
        sleep_after: seconds (None: never). Once every cup has stood still (pose unchanged
            within ``SLEEP_DISTANCE`` and ``SLEEP_ANGLE``) for this long and no spilled particle
            is still moving, :meth:`step` holds the liquid as it is instead of integrating it:
            a settled liquid in a still cup is at rest, and what the solver would add is its
            numerical jitter (surface particles at several cm/s). Any cup motion wakes it at
            once. The physics engines' sleeping of resting bodies, applied to the liquid.
    """

    def __init__(
        self,
        cavity: CupCavity | Sequence[CupCavity],
        num_envs: int = 1,
        fill_height: float = 0.06,
        particle_spacing: float = 0.005,
        device: str = "cpu",
        cavity_offset: float | ArrayLike = 0.0,
        *,
        solver_iterations: int = 3,
        scheme: str = "pbf",
        sound_speed: float = 5.0,
        artificial_viscosity: float | None = None,
        viscosity: float = WATER_VISCOSITY,
        density_mode: str | None = None,
        density_diffusion: float | None = None,
        max_substep_dt: float = 1.0 / 300.0,
        smoothing_ratio: float | None = None,
        xsph_viscosity: float | None = None,
        vorticity_epsilon: float = 0.0,
        relaxation: float = 0.05,
        scorr_k: float = 0.1,
        scorr_dq: float = 0.2,
        scorr_n: int = 4,
        capacity_fill_height: float | None = None,
        max_substeps: int = 64,
        rest_speed: float = 0.03,
        rest_substeps: int = 30,
        max_boxes: int = 8,
        particle_capacity: int = 0,
        profile_capacity: int = 0,
        pair_loops: str = "auto",
        sleep_after: float | None = None,
    ) -> None:
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
        E = int(num_envs)
        s = float(particle_spacing)
        if not math.isfinite(s) or s <= 0:
            raise ValueError(f"particle_spacing must be finite and > 0 (m), got {s}")
        cavities = _cavity_list(cavity, E, s)
        if scheme not in SCHEMES:
            raise ValueError(f"scheme must be one of {SCHEMES}, got {scheme!r}")
        if xsph_viscosity is None:
            xsph_viscosity = DEFAULT_XSPH[scheme]
        if smoothing_ratio is None:
            smoothing_ratio = DEFAULT_SMOOTHING_RATIO[scheme]
        if density_mode is None:
            # PBF projects positions onto the summed density.
            density_mode = "continuity" if scheme == "wcsph" else "summation"
        if density_mode not in DENSITY_MODES:
            raise ValueError(f"density_mode must be one of {DENSITY_MODES}, got {density_mode!r}")
        if density_mode == "continuity" and scheme != "wcsph":
            raise ValueError('density_mode="continuity" needs scheme="wcsph"; "pbf" projects '
                             "onto the summed density")
        if artificial_viscosity is None:
            artificial_viscosity = DEFAULT_ARTIFICIAL_VISCOSITY[density_mode]
        if density_diffusion is None:
            density_diffusion = DEFAULT_DENSITY_DIFFUSION
        elif density_mode != "continuity":
            raise ValueError('density_diffusion is a setting of density_mode="continuity"; got '
                             f"density_mode={density_mode!r}")
        if not (math.isfinite(density_diffusion) and density_diffusion >= 0):
            raise ValueError(f"density_diffusion must be finite and >= 0, got {density_diffusion}")
        if not (math.isfinite(viscosity) and viscosity >= 0):
            raise ValueError(f"viscosity must be a finite kinematic viscosity >= 0 (m^2/s), "
                             f"got {viscosity}")
        if scheme == "pbf" and viscosity != WATER_VISCOSITY:
            raise ValueError(f'viscosity is modelled by scheme="wcsph"; with "pbf" the valid '
                             f"value is water's {WATER_VISCOSITY} m^2/s, got {viscosity}")
        if not (sound_speed > 0 and artificial_viscosity >= 0):
            raise ValueError("sound_speed must be > 0 (m/s) and artificial_viscosity >= 0")
        if solver_iterations < 1 or max_substeps < 1 or max_substep_dt <= 0:
            raise ValueError("solver_iterations, max_substeps must be >= 1; max_substep_dt > 0")
        if smoothing_ratio < 1.2 or smoothing_ratio > 3.0:
            raise ValueError("smoothing_ratio must be in [1.2, 3.0]")
        if pair_loops not in PAIR_LOOPS:
            raise ValueError(f"pair_loops must be one of {PAIR_LOOPS}, got {pair_loops!r}")
        if not math.isfinite(vorticity_epsilon) or vorticity_epsilon < 0:
            raise ValueError(f"vorticity_epsilon must be finite and >= 0 (m/s), got "
                             f"{vorticity_epsilon}")
        if sleep_after is not None and not (math.isfinite(sleep_after) and sleep_after >= 0):
            raise ValueError(f"sleep_after must be None or a finite number of seconds >= 0, "
                             f"got {sleep_after}")
        self.arch = ensure_taichi(device)
        if pair_loops == "auto":
            pair_loops = "half" if self.arch == ti.cpu else "full"
        if pair_loops == "half" and self.arch != ti.cpu:
            raise ValueError('pair_loops="half" runs on one CPU thread; use "full" or "auto" '
                             f"with device={device!r}")
        if scheme == "wcsph" and pair_loops != "half":
            raise ValueError('scheme="wcsph" runs on the "half" pair loops (CPU) only; use '
                             f'scheme="pbf" with pair_loops={pair_loops!r}')
        self.pair_loops = pair_loops
        self.half = pair_loops == "half"
        self.device = device
        self.num_envs = E
        self.cavities = cavities
        self.spacing = s
        # WCSPH is explicit: its substep obeys the acoustic CFL condition dt <= 0.4 h / c and
        # the viscous one dt <= 0.125 (h / 2)^2 / nu (Morris et al. 1997, smoothing length h / 2).
        self.max_substep_dt = float(max_substep_dt) if scheme == "pbf" else min(
            float(max_substep_dt), 0.4 * smoothing_ratio * s / sound_speed,
            0.125 * (0.5 * smoothing_ratio * s) ** 2 / viscosity if viscosity > 0 else math.inf)
        self.max_substeps = int(max_substeps)
        self.fill_height = _per_env(fill_height, E, "fill_height")
        self._check_fill(self.fill_height, range(E))
        cap_fill = self.fill_height if capacity_fill_height is None else _per_env(
            capacity_fill_height, E, "capacity_fill_height")
        self._check_fill(cap_fill, range(E))
        self.cavity_offset = _per_env(cavity_offset, E, "cavity_offset")
        self.base_thickness = base_thickness(cavities, self.cavity_offset)
        self._reach = cup_reach(cavities, self.cavity_offset)
        self.rest_density = 1000.0  # kg/m^3 (water)
        self.P = max(int(particle_capacity),
                     max(len(c.lattice_fill(f, s)) for c, f in zip(cavities, cap_fill)))
        self.N = E * self.P
        self.scorr_n = int(scorr_n)
        self.sleep_after = None if sleep_after is None else float(sleep_after)
        self.integrates_density = density_mode == "continuity"
        self.sound_speed = float(sound_speed)
        self._cup_velocity = np.zeros((E, 3), np.float64)  # m/s over the last step

        # ------------------------------------------------------------ the solver's parts
        prm = SolverParams.build(
            num_envs=E, particles_per_env=self.P, spacing=s, smoothing_ratio=smoothing_ratio,
            solver_iterations=solver_iterations, max_substeps=max_substeps,
            scheme=scheme, sound_speed=sound_speed, artificial_viscosity=artificial_viscosity,
            viscosity=viscosity if scheme == "wcsph" else 0.0, density_mode=density_mode,
            density_diffusion=density_diffusion,
            pair_loops=pair_loops, is_cpu=self.arch == ti.cpu, rest_density=self.rest_density,
            relaxation=relaxation, scorr_k=scorr_k, scorr_dq=scorr_dq,
            xsph_viscosity=xsph_viscosity, vorticity_epsilon=vorticity_epsilon,
            rest_speed=rest_speed, rest_substeps=rest_substeps, max_boxes=max_boxes)
        self.params = prm
        self.h = prm.h
        self.iters = prm.solver_iterations
        self.particle_mass = prm.particle_mass
        self.vorticity = prm.vorticity
        self.max_boxes = prm.max_boxes
        self._s0, self._g0 = prm.lattice_sum, prm.lattice_grad2
        # Every field is allocated before the first upload (one Taichi field tree).
        self.particles = ParticleFields(prm)
        self.geometry = CupGeometry(prm, *profile_capacities(cavities, profile_capacity))
        self.constraints = PBFConstraints(prm, self.particles, self.geometry)
        self.grid = NeighbourGrid(prm, self.particles, self.geometry)
        layout = HalfPairLoops if self.half else FullPairLoops
        if scheme == "wcsph":
            layout = WcsphPairLoops
        self.loops: SubstepLoops = layout(prm, self.particles, self.geometry, self.grid,
                                          self.constraints)
        self.pos, self.vel = self.particles.pos, self.particles.vel
        self.state, self.omega = self.particles.state, self.particles.omega

        self.geometry.upload_cavities(cavities, self.cavity_offset, self.base_thickness)
        self.constraints.upload_wall_tables(
            *wall_tables(s, prm.h, prm.lattice_sum, prm.wall_table_size))
        self.geometry.upload_obstacles(np.zeros((E, 0, 6)), np.full(E, -1e3))  # none yet

        # ------------------------------------------------------------ host-side state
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
        E, P = self.num_envs, self.P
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
        if self._prev_pose is None:
            if env_idx is not None and len(envs) != E:
                raise ValueError("the first reset() must cover all envs (env_idx=None)")
            self._prev_pose = np.zeros((E, 7), np.float32)
            pos = np.zeros((self.N, 3), np.float32)
            vel = np.zeros((self.N, 3), np.float32)
            state = np.zeros(self.N, np.int32)
            rest = np.zeros(self.N, np.int32)
            density = np.ones(self.N, np.float32)
        else:
            pos, vel = pt.pos.to_numpy(), pt.vel.to_numpy()
            state, rest = pt.state.to_numpy(), pt.rest_count.to_numpy()
            density = pt.density.to_numpy() if self.integrates_density else None
        pose32 = poses.astype(np.float32)
        for k, e in enumerate(envs):
            c = self.cavities[e]
            local = c.lattice_fill(float(fills[k]), self.spacing, seed=int(e))
            if len(local) > P:
                raise ValueError(
                    f"fill_height={fills[k]} m needs {len(local)} particles in env {e} but the "
                    f"capacity is {P}; pass capacity_fill_height to the constructor"
                )
            local = local.copy()
            local[:, 2] += self.cavity_offset[e]
            rot = quat_to_matrix(pose32[k, 3:].astype(np.float64))
            world = local @ rot.T + pose32[k, :3].astype(np.float64)
            sl = slice(e * P, (e + 1) * P)
            pos[sl] = 0.0
            vel[sl] = 0.0
            state[sl] = INACTIVE
            rest[sl] = 0
            pos[e * P: e * P + len(local)] = world
            state[e * P: e * P + len(local)] = IN_CUP
            if self.integrates_density:
                self._cup_velocity[e] = 0.0
                # At rest: rest density plus the hydrostatic compression g depth / c^2.
                depth = np.maximum(float(fills[k]) - local[:, 2] + self.cavity_offset[e], 0.0)
                density[sl] = 1.0
                density[e * P: e * P + len(local)] = 1.0 + GRAVITY * depth / self.sound_speed**2
            self._prev_pose[e] = pose32[k]
        pt.pos.from_numpy(pos)
        pt.vel.from_numpy(vel)
        pt.state.from_numpy(state)
        pt.rest_count.from_numpy(rest)
        if self.integrates_density:
            pt.density.from_numpy(density)
            wall_psi = pt.wall_psi.to_numpy()
            for e in envs:
                # The hydrostatic start stands for the whole density; the wall's part at the
                # first substep is only recorded, so later changes of it are tracked.
                wall_psi[e * P: (e + 1) * P] = -1.0
            pt.wall_psi.from_numpy(wall_psi)
        self._force_rebuild(envs)
        pt.reduce(self._out)
        wrench = self._wrench.copy()
        self._collect(None)
        wrench[envs] = 0.0
        self._wrench = wrench
        self._still_pose, self._still_time = None, 0.0  # a refilled liquid starts awake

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
            raise RuntimeError("PBFFluid.step() called before reset()")
        dt = float(dt)
        if not math.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be a finite positive number of seconds, got {dt}")
        poses = self._poses(cup_poses, self.num_envs).astype(np.float32).astype(np.float64)
        if self._sleeps(poses, dt):
            self.last_num_substeps = 0
            if self.integrates_density:
                self._cup_velocity[:] = np.nan  # a held step: no acceleration across it
            return
        n = self._num_substeps(poses, dt)
        self.last_num_substeps = n
        pose_mats = substep_pose_matrices(self._prev_pose.astype(np.float64), poses, n,
                                          self.max_substeps)
        if self.integrates_density:
            velocity = (poses[:, :3] - self._prev_pose[:, :3].astype(np.float64)) / dt
            acceleration = np.nan_to_num((velocity - self._cup_velocity) / dt)
            # Past g the liquid is not near rest in its cup; the diffusion's reference stays
            # bounded when a cup is jerked.
            norm = np.linalg.norm(acceleration, axis=1, keepdims=True)
            acceleration *= np.minimum(1.0, GRAVITY / np.maximum(norm, 1e-12))
            self.loops.set_cup_acceleration(acceleration)
            self._cup_velocity = velocity.astype(np.float32).astype(np.float64)  # as stored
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
        if self.integrates_density:
            state["density"] = pt.density.to_numpy().reshape(E, P)
            state["wall_psi"] = pt.wall_psi.to_numpy().reshape(E, P)
            state["cup_velocity"] = self._cup_velocity.astype(np.float32)
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        E, P = self.num_envs, self.P
        shapes = {"positions": (E, P, 3), "velocities": (E, P, 3), "active": (E, P),
                  "spilled": (E, P), "frozen": (E, P), "rest_steps": (E, P),
                  "prev_pose": (E, 7), "max_speed": (1,), "wrench": (E, 6),
                  "still_time": (1,), "still_pose": (E, 7)}
        if self.integrates_density:
            shapes |= {"density": (E, P), "wall_psi": (E, P), "cup_velocity": (E, 3)}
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
        if self.integrates_density:
            pt.density.from_numpy(arrs["density"].astype(np.float32).reshape(-1))
            pt.wall_psi.from_numpy(arrs["wall_psi"].astype(np.float32).reshape(-1))
            self._cup_velocity = arrs["cup_velocity"].astype(np.float64)
        self._prev_pose = arrs["prev_pose"].astype(np.float32)
        self._force_rebuild()
        pt.reduce(self._out)
        self._collect(None)
        self._vmax = float(np.float32(arrs["max_speed"][0]))
        self._wrench = arrs["wrench"].astype(np.float64)
        self._still_time = float(np.asarray(state["still_time"]).reshape(-1)[0])
        self._still_pose = np.asarray(state["still_pose"], np.float64).reshape(E, 7)
