"""Batched Position Based Fluids (Macklin & Mueller 2013) inside moving cups, in Taichi.

Design (why it looks like this):
* All environments share one set of flat particle fields of size ``num_envs * P``; particle i
  belongs to env ``i // P``.  The neighbour grid is one uniform grid whose keys wrap modulo a
  small per-env block (no hash collisions within a search), so every env steps in the same few
  kernel launches.
* Neighbours come from Verlet candidate lists (all same-env particles within h + skin), rebuilt
  for an env only when one of its particles moved more than skin/2 since the last build (world
  frame, or cup frame while all its liquid is in the cup); other substeps just filter them.
* Two ways to run the neighbour sums (``pair_loops``).  On CPU ("half", the default there) a
  whole step is one serial Taichi launch and each pair is evaluated once: rows run in cell order
  and scatter the mirrored term of every pair into the later particle's partial sum (see
  ``half_pair_passes``).  On a CPU, handing a parallel loop to Taichi's thread pool and
  launching a kernel from Python each cost about as much as a whole pair pass over a few
  thousand particles, so one thread without them beats several with them
  (``benchmarks/bench_fluid.py`` measures the two side by side).
  On CUDA ("full") one substep is one kernel of parallel loops (predict, grid counting sort,
  candidate lists, neighbour lists + first lambda, lambda/delta iterations with the velocity
  update fused into the last delta pass, XSPH) and every particle sums all its neighbours.
* Simulation happens in the world frame.  The cup boundary is evaluated by transforming a particle
  into the cup frame with the cup pose interpolated at the end of the substep, so no fictitious
  forces are needed and a moving wall simply pushes particles (PBD style).
* Liquid in the cup is constrained to the *cavity* (exact SDF of the revolved inner polyline, open
  at the top).  Liquid that leaves the cavity volume above the rim is flagged spilled for good and
  then collides with the *outside* of the cup (solid wall + base polygon), the floor plane and the
  obstacle boxes.  Spilled particles that stay slow for a while are frozen and skipped.
"""



import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import taichi as ti
from numpy.typing import ArrayLike, NDArray

from ._sph import lattice_constants, wall_tables
from ._ti import ensure_taichi
from .cavity import CupCavity
from .pose import as_pose_array, quat_to_matrix, slerp

__all__ = ["PBFFluid"]

GRAVITY = 9.81  # m/s^2, along -z of the world frame

# Particle states (i32 field).
INACTIVE, IN_CUP, SPILLED, FROZEN = 0, 1, 2, 3
# A cup counts as still (for ``sleep_after``) within these of the pose where it came to rest.
SLEEP_DISTANCE = 1e-4  # m
SLEEP_ANGLE = 2e-3  # rad; above float32 quaternion noise
PAIR_LOOPS = ("auto", "half", "full")



def _to_numpy(x: Any) -> NDArray[np.float64]:
    """Accept numpy arrays, torch tensors (any device) or sequences."""
    if hasattr(x, "detach") and hasattr(x, "cpu"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


@ti.data_oriented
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
        max_substep_dt: cap on the substep (s); keeps gravity compression per substep small.
        smoothing_ratio: kernel radius h / s.
        xsph_viscosity: XSPH coefficient c (dimensionless, weights normalised to sum ~1).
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
        max_substeps: upper bound on substeps per :meth:`step`.
        rest_speed, rest_substeps: spilled particles slower than ``rest_speed`` (m/s) for
            ``rest_substeps`` consecutive substeps are frozen.
        max_boxes: capacity of obstacle boxes per env.
        sleep_after: seconds (None: never). Once every cup has stood still (pose unchanged
            within ``SLEEP_POSE_TOLERANCE``) for this long and no spilled particle is still
            moving, :meth:`step` holds the liquid as it is instead of integrating it: a settled
            liquid in a still cup is at rest, and what the solver would add is its numerical
            jitter (surface particles at several cm/s). Any cup motion wakes it at once. The
            physics engines' sleeping of resting bodies, applied to the liquid.
        pair_loops: how the neighbour sums run. "half" (CPU only): one thread walks the
            particles in order and evaluates each pair once, adding its term to both particles
            (the sums are symmetric or antisymmetric in i, j), so no loop is handed to the
            thread pool.  "full": every particle sums over all its neighbours in parallel
            loops, each pair evaluated twice (the GPU way).  "auto" (default) picks "half" on
            CPU and "full" on CUDA.  Both give the same physics up to float rounding.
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
        max_substep_dt: float = 1.0 / 300.0,
        smoothing_ratio: float = 2.0,
        xsph_viscosity: float = 0.01,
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
        if isinstance(cavity, CupCavity):
            cavities = [cavity] * E
        else:
            cavities = list(cavity)
            if len(cavities) != E or not all(isinstance(c, CupCavity) for c in cavities):
                raise ValueError(
                    "cavity must be a CupCavity or a list of num_envs CupCavity objects "
                    f"(num_envs={E}, got {len(cavities)} items)"
                )
        s = float(particle_spacing)
        if not math.isfinite(s) or s <= 0:
            raise ValueError(f"particle_spacing must be finite and > 0 (m), got {s}")
        for k, c in enumerate(cavities):
            if c.min_radius / s < 3.0:
                raise ValueError(
                    f"particle_spacing={s} m is too coarse for cavity {k} (min radius "
                    f"{c.min_radius} m): need at least 3 particles across the radius, i.e. "
                    f"spacing <= {c.min_radius / 3.0:.4g} m"
                )
        if solver_iterations < 1 or max_substeps < 1 or max_substep_dt <= 0:
            raise ValueError("solver_iterations, max_substeps must be >= 1; max_substep_dt > 0")
        if smoothing_ratio < 1.2 or smoothing_ratio > 3.0:
            raise ValueError("smoothing_ratio must be in [1.2, 3.0]")
        if pair_loops not in PAIR_LOOPS:
            raise ValueError(f"pair_loops must be one of {PAIR_LOOPS}, got {pair_loops!r}")
        self.arch = ensure_taichi(device)
        if pair_loops == "auto":
            pair_loops = "half" if self.arch == ti.cpu else "full"
        if pair_loops == "half" and self.arch != ti.cpu:
            raise ValueError('pair_loops="half" runs on one CPU thread; use "full" or "auto" '
                             f"with device={device!r}")
        self.pair_loops = pair_loops
        self.half = pair_loops == "half"
        self.device = device
        self.num_envs = E
        self.cavities = cavities
        self.spacing = s
        self.h = smoothing_ratio * s
        self.iters = int(solver_iterations)
        self.max_substep_dt = float(max_substep_dt)
        self.max_substeps = int(max_substeps)
        self.fill_height = self._per_env(fill_height, E, "fill_height")
        self._check_fill(self.fill_height, range(E))
        cap_fill = self.fill_height if capacity_fill_height is None else self._per_env(
            capacity_fill_height, E, "capacity_fill_height")
        self._check_fill(cap_fill, range(E))
        self.cavity_offset = self._per_env(cavity_offset, E, "cavity_offset")
        self.base_thickness = np.where(
            self.cavity_offset > 0, self.cavity_offset,
            np.array([c.wall_thickness for c in cavities]))
        self.rest_density = 1000.0  # kg/m^3 (water)
        self.particle_mass = self.rest_density * s**3
        # particle_capacity / profile_capacity reserve room so set_cavities() can later swap in
        # bigger cups without reallocating fields (which would recompile every kernel).
        self.P = max(int(particle_capacity),
                     max(len(c.lattice_fill(f, s)) for c, f in zip(cavities, cap_fill)))
        self.N = E * self.P
        # Reach of the cup geometry from the body origin: bounds wall speed from rotation.
        self._reach = np.array([
            math.hypot(c.max_radius + c.wall_thickness, abs(off) + c.rim_height)
            for c, off in zip(cavities, self.cavity_offset)
        ])

        # ------------------------------------------------------------ constants
        h = self.h
        s0, g0 = lattice_constants(s, h)
        self._s0, self._g0 = s0, g0
        self.c_poly6 = 315.0 / (64.0 * math.pi * h**9) / s0  # normalised W~ = W / S0
        self.c_spiky = 45.0 / (math.pi * h**6) / s0
        self.eps = relaxation * g0
        # s_corr = -k * (W(r)/W(dq))^n / G0: 1/G0 is the |lambda| that a unit density error
        # produces in the rest lattice, so k is a fraction of that (scale-free).  In raw SI
        # units Macklin's k=0.1 would be ~1e-6 of lambda at h = 1e-2 m (no effect) or, in the
        # rho0 form, scale with h^-6 (explodes); normalising removes the guesswork.
        self.scorr_coef = -scorr_k / g0
        self.w_dq = self.c_poly6 * (h * h - (scorr_dq * h) ** 2) ** 3
        self.scorr_n = int(scorr_n)
        self.xsph = float(xsph_viscosity)
        if not math.isfinite(vorticity_epsilon) or vorticity_epsilon < 0:
            raise ValueError(f"vorticity_epsilon must be finite and >= 0 (m/s), got "
                             f"{vorticity_epsilon}")
        self.vorticity = float(vorticity_epsilon)
        self.margin = 0.5 * s  # particle centres keep half a spacing from every surface
        self.max_dp = 0.5 * s  # per-iteration correction cap (robustness under hard shakes)
        self.friction = 0.5  # tangential displacement kept on floor/box/outer-wall contact
        self.rest_speed = float(rest_speed)
        self.max_speed = 10.0  # m/s, far above robot-induced liquid speeds
        self.rest_substeps = int(rest_substeps)
        if sleep_after is not None and not (math.isfinite(sleep_after) and sleep_after >= 0):
            raise ValueError(f"sleep_after must be None or a finite number of seconds >= 0, "
                             f"got {sleep_after}")
        self.sleep_after = None if sleep_after is None else float(sleep_after)
        self.n_table = 64
        psi_w, psi_g = wall_tables(s, h, s0, self.n_table)
        self.max_nb = 64
        # Verlet candidate lists: every same-env particle within h + skin at the last rebuild.
        # While no particle has moved more than skin / 2 since (in the world or, when the whole
        # env is in its cup, in the cup frame), they hold every pair within h, so a substep
        # only filters them instead of searching the grid.
        self.skin = 0.25 * self.h
        self.reach = self.h + self.skin
        self.max_vb = 128
        self.cell_size = 0.5 * self.reach  # along x (keys are row-contiguous in x)
        self.cell_yz = self.reach  # along y and z: fewer (y, z) rows to visit per particle
        # Grid keys: cells wrap modulo row_w in x and row_yz in y and z (powers of two), one
        # block of row_w * row_yz^2 slots per env.  Cells that share a key are 8 cells (8 R)
        # apart in y or z or 16 half cells in x, so the distance test alone rejects them and
        # a search needs no cell check.
        self.row_w = 16
        self.row_yz = 8
        self.keys_per_env = self.row_w * self.row_yz**2
        self.table_size = E * self.keys_per_env
        self.max_boxes = int(max_boxes)
        self.is_cpu = self.arch == ti.cpu
        self.serial_small_loops = self.is_cpu and E <= 8

        # ------------------------------------------------------------ geometry per env
        nvin = max([int(profile_capacity)] + [len(c.inner_polyline()) for c in cavities])
        nsol = max([2 * int(profile_capacity) + 2]
                   + [len(c.solid_polyline(1.0)) for c in cavities])
        vin = np.zeros((E, nvin, 2), np.float32)
        sol = np.zeros((E, nsol, 2), np.float32)
        nv_in = np.zeros(E, np.int32)
        nv_sol = np.zeros(E, np.int32)
        for e, c in enumerate(cavities):
            a = c.inner_polyline()
            b = c.solid_polyline(float(self.base_thickness[e]))
            vin[e, : len(a)] = a
            sol[e, : len(b)] = b
            nv_in[e], nv_sol[e] = len(a), len(b)

        # ------------------------------------------------------------ fields
        N, T, S = self.N, self.table_size, self.max_substeps
        vec3 = ti.types.vector(3, ti.f32)
        self.pos = ti.Vector.field(3, ti.f32, N)
        self.vel = ti.Vector.field(3, ti.f32, N)
        self.vtmp = ti.Vector.field(3, ti.f32, N)
        self.omega = ti.Vector.field(3, ti.f32, N if vorticity_epsilon > 0 else 1)  # SPH curl
        self.pp0 = ti.Vector.field(3, ti.f32, N)  # predicted position before any projection
        self.pA = ti.Vector.field(3, ti.f32, N)
        # "full" loops only (the "half" layout has its own pair lists and updates in place).
        NF = 1 if self.half else N
        self.pB = ti.Vector.field(3, ti.f32, NF)
        self.bufs = [self.pA, self.pB]
        self.lam = ti.field(ti.f32, N)
        # "half" pair loops (see half_pair_passes): rows in cell order per env, each pair once
        # in a compact list, and partial sums that earlier rows scattered into particle j.
        NH = N if self.half else 1
        self.row_particle = ti.field(ti.i32, NH)  # row k = e * P + r holds this particle
        self.num_rows = ti.field(ti.i32, E)
        self.pair_start = ti.field(ti.i32, NH + 1)
        self.pair_capacity = NH * self.max_nb
        self.pair_j = ti.field(ti.i32, NH * self.max_nb)
        self.pair_grad = ti.Vector.field(3, ti.f32, NH * self.max_nb)  # grad_i W_ij, this pass
        self.pair_scorr = ti.field(ti.f32, NH * self.max_nb)
        self.acc_rho = ti.field(ti.f32, NH)
        self.acc_g2 = ti.field(ti.f32, NH)
        self.acc_g = ti.Vector.field(3, ti.f32, NH)
        self.acc_v = ti.Vector.field(3, ti.f32, NH)
        self.bd = ti.field(ti.f32, N)  # distance to the cavity wall (large if none)
        self.bn = ti.Vector.field(3, ti.f32, N)  # inward cavity normal (world)
        self.state = ti.field(ti.i32, N)
        self.rest = ti.field(ti.i32, N)
        self.key = ti.field(ti.i32, N)
        self.sorted = ti.field(ti.i32, N)
        self.spos = ti.Vector.field(3, ti.f32, N)  # positions in sorted (cell) order
        self.nbc = ti.field(ti.i32, NF)
        self.nb = ti.field(ti.i32, (NF, self.max_nb))
        self.vbc = ti.field(ti.i32, N)
        self.vb = ti.field(ti.i32, (N, self.max_vb))
        self.pbw = ti.Vector.field(3, ti.f32, N)  # world position at the last list rebuild
        self.pbl = ti.Vector.field(3, ti.f32, N)  # same in the cup frame
        self.moved_w = ti.field(ti.i32, E)  # a particle moved > skin/2 in the world frame
        self.moved_c = ti.field(ti.i32, E)  # ... in the cup frame (or one is not in the cup)
        self.force_rebuild = ti.field(ti.i32, E)
        self.rebuild = ti.field(ti.i32, E)
        self.any_rebuild = ti.field(ti.i32, ())
        self.count = ti.field(ti.i32, T)
        self.start = ti.field(ti.i32, T + 1)
        self.cursor = ti.field(ti.i32, T)
        self.block = 256
        self.nblocks = (T + self.block - 1) // self.block
        self.blocksum = ti.field(ti.i32, self.nblocks + 1)
        self.imp = ti.Vector.field(3, ti.f32, N)  # impulse from the cup on each particle (N s)
        self.timp = ti.Vector.field(3, ti.f32, N)  # angular impulse about the cup origin
        # Cup pose per substep boundary: [R | origin] (3 x 4), one upload per step.
        self.poseT = ti.Matrix.field(3, 4, ti.f32, (S + 1, E))
        self.offset = ti.field(ti.f32, E)
        self.rimH = ti.field(ti.f32, E)
        self.rimR = ti.field(ti.f32, E)
        self.nvin = ti.field(ti.i32, E)
        self.nvsol = ti.field(ti.i32, E)
        self.vin = ti.Vector.field(2, ti.f32, (E, nvin))
        self.vsol = ti.Vector.field(2, ti.f32, (E, nsol))
        self.floor = ti.field(ti.f32, E)
        self.nbox = ti.field(ti.i32, E)
        self.box_c = ti.Vector.field(3, ti.f32, (E, self.max_boxes))
        self.box_h = ti.Vector.field(3, ti.f32, (E, self.max_boxes))
        self.psiW = ti.field(ti.f32, self.n_table + 1)
        self.psiG = ti.field(ti.f32, self.n_table + 1)
        # F(3), tau(3), vmax, n_in_cup, n_spilled, n_act: written by _reduce straight into this
        # host array (an ndarray argument), which saves a separate to_numpy launch per step.
        self._out = np.zeros((E, 11), np.float32)
        self._vec3 = vec3

        self.offset.from_numpy(self.cavity_offset.astype(np.float32))
        self.rimH.from_numpy(np.array([c.rim_height for c in cavities], np.float32))
        self.rimR.from_numpy(np.array([c.rim_radius for c in cavities], np.float32))
        self.nvin.from_numpy(nv_in)
        self.nvsol.from_numpy(nv_sol)
        self.vin.from_numpy(vin)
        self.vsol.from_numpy(sol)
        self.psiW.from_numpy(psi_w)
        self.psiG.from_numpy(psi_g)
        self.floor.from_numpy(np.full(E, -1e3, np.float32))  # no floor until set_obstacles
        self.nbox.from_numpy(np.zeros(E, np.int32))

        # ------------------------------------------------------------ host-side state
        self._prev_pose: NDArray[np.float32] | None = None
        self._vmax = 0.0
        self._wrench = np.zeros((E, 6), np.float64)
        self._counts = np.zeros((E, 3), np.int64)  # in-cup, spilled(+frozen), active
        self._num_falling = 0  # spilled particles not yet frozen, all envs
        self._still_time = 0.0  # s every cup has stood still (for sleep_after)
        self._still_pose: NDArray[np.float64] | None = None  # where they came to rest
        self.last_num_substeps = 0

    # ================================================================== validation helpers
    @staticmethod
    def _per_env(value: float | ArrayLike, n: int, name: str) -> NDArray[np.float64]:
        arr = _to_numpy(value)
        if arr.ndim == 0:
            arr = np.full(n, float(arr))
        if arr.shape != (n,):
            raise ValueError(f"{name} must be a float or an array of shape ({n},), got "
                             f"{arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be finite")
        return arr.astype(np.float64)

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

    # ================================================================== Taichi helpers
    @ti.func
    def row_base(self, cy: ti.i32, cz: ti.i32, e: ti.i32) -> ti.i32:
        m = self.row_yz - 1
        return ((e * self.row_yz + (cz & m)) * self.row_yz + (cy & m)) * self.row_w

    @ti.func
    def hash_key(self, c: ti.template(), e: ti.i32) -> ti.i32:
        # Row-contiguous keys: the (y, z, env) row picks a block of row_w slots and x indexes
        # inside it, so neighbouring x cells are neighbouring keys.
        return self.row_base(c[1], c[2], e) + (c[0] & (self.row_w - 1))

    @ti.func
    def w_poly(self, r2: ti.f32) -> ti.f32:
        x = self.h * self.h - r2
        return self.c_poly6 * x * x * x

    @ti.func
    def s_corr(self, w: ti.f32) -> ti.f32:
        """Tensile-instability term of a pair whose (normalised) poly6 weight is w."""
        sc = w / self.w_dq
        sc2 = sc * sc
        return self.scorr_coef * sc2 * sc2

    @ti.func
    def grad_spiky(self, d: ti.template(), r: ti.f32):
        x = self.h - r
        return -self.c_spiky * x * x / r * d

    @ti.func
    def table(self, f: ti.template(), d: ti.f32) -> ti.f32:
        u = ti.min(ti.max(d / self.h, 0.0), 1.0) * self.n_table
        k = ti.min(ti.cast(ti.floor(u), ti.i32), self.n_table - 1)
        a = u - k
        return f[k] * (1.0 - a) + f[k + 1] * a

    @ti.func
    def poseR(self, s: ti.i32, e: ti.i32):
        m = self.poseT[s, e]
        return ti.Matrix([[m[0, 0], m[0, 1], m[0, 2]], [m[1, 0], m[1, 1], m[1, 2]],
                          [m[2, 0], m[2, 1], m[2, 2]]])

    @ti.func
    def poseO(self, s: ti.i32, e: ti.i32):
        m = self.poseT[s, e]
        return ti.Vector([m[0, 3], m[1, 3], m[2, 3]])

    @ti.func
    def to_local(self, p, e: ti.i32, s: ti.i32):
        q = self.poseR(s, e).transpose() @ (p - self.poseO(s, e))
        q[2] -= self.offset[e]
        return q

    @ti.func
    def from_local(self, q, e: ti.i32, s: ti.i32):
        ql = q
        ql[2] += self.offset[e]
        return self.poseR(s, e) @ ql + self.poseO(s, e)

    @ti.func
    def radial(self, q):
        r = ti.sqrt(q[0] * q[0] + q[1] * q[1])
        er = ti.Vector([1.0, 0.0])
        if r > 1e-9:
            er = ti.Vector([q[0] / r, q[1] / r])
        return r, er

    @ti.func
    def seg_closest(self, qq, e: ti.i32, k: ti.i32):
        """Squared distance, closest point and unit normal of inner profile segment k."""
        a = self.vin[e, k]
        b = self.vin[e, k + 1]
        ab = b - a
        t = ti.min(ti.max((qq - a).dot(ab) / ab.dot(ab), 0.0), 1.0)
        c = a + t * ab
        return (qq - c).dot(qq - c), c, ti.Vector([-ab[1], ab[0]]).normalized()

    @ti.func
    def project_cavity(self, p, e: ti.i32, s: ti.i32):
        """Keep an in-cup particle >= margin inside the open cavity.

        Returns (new world position, distance to the cavity wall, inward world normal)."""
        q = self.to_local(p, e, s)
        r, er = self.radial(q)
        z = q[2]
        qq = ti.Vector([r, z])
        nv = self.nvin[e]
        # Wall segments k = 1 .. nv-2 rise strictly in z (segment 0 is the floor).  Start at
        # the one spanning z (binary search) and walk down/up only while a segment's z range
        # is nearer than the best distance so far: a few segments instead of the whole profile.
        lo = 1
        hi = nv - 2
        while lo < hi:
            mid = (lo + hi + 1) // 2
            if self.vin[e, mid][1] <= z:
                lo = mid
            else:
                hi = mid - 1
        kc = lo
        best, cbest, nseg = self.seg_closest(qq, e, 0)
        d2, c, nk = self.seg_closest(qq, e, kc)
        if d2 < best:
            best, cbest, nseg = d2, c, nk
        k = kc - 1
        while k >= 1:
            gap = z - self.vin[e, k + 1][1]
            if gap > 0.0 and gap * gap >= best:
                break
            d2, c, nk = self.seg_closest(qq, e, k)
            if d2 < best:
                best, cbest, nseg = d2, c, nk
            k -= 1
        k = kc + 1
        while k <= nv - 2:
            gap = self.vin[e, k][1] - z
            if gap > 0.0 and gap * gap >= best:
                break
            d2, c, nk = self.seg_closest(qq, e, k)
            if d2 < best:
                best, cbest, nseg = d2, c, nk
            k += 1
        rf = self.rimR[e]  # above the rim
        a = self.vin[e, kc]
        b = self.vin[e, kc + 1]
        if z < self.vin[e, 1][1]:
            rf = self.vin[e, 1][0]
        elif z <= b[1]:
            rf = a[0] + (z - a[1]) / (b[1] - a[1]) * (b[0] - a[0])
        dist = ti.sqrt(best)
        inside = z >= 0.0 and r <= rf
        n_in = nseg
        if dist > 1e-7:
            n_in = (qq - cbest) / dist
            if not inside:
                n_in = -n_in
        d_signed = dist if inside else -dist
        pn = p
        # Above the rim and outside its radius (or far above it) the particle is leaving the
        # cup: leave it free, it is flagged spilled at the end of the substep.  Pulling it back
        # to the lip would be a large, non-physical jump (and a velocity spike).
        leaving = z > self.rimH[e] and (r > self.rimR[e] or z > self.rimH[e] + self.rimR[e])
        if d_signed < self.margin and not leaving:
            qn = qq + (self.margin - d_signed) * n_in
            ql = ti.Vector([qn[0] * er[0], qn[0] * er[1], qn[1]])
            pn = self.from_local(ql, e, s)
            d_signed = self.margin
        nw = self.poseR(s, e) @ ti.Vector([n_in[0] * er[0], n_in[0] * er[1], n_in[1]])
        return pn, d_signed, nw

    @ti.func
    def project_outside(self, p, x_prev, e: ti.i32, s: ti.i32):
        """Spilled particle: push out of the cup solid, floor plane and obstacle boxes."""
        q = self.to_local(p, e, s)
        r, er = self.radial(q)
        qq = ti.Vector([r, q[2]])
        best = 1e30
        cbest = ti.Vector([0.0, 0.0])
        nseg = ti.Vector([0.0, 1.0])
        crossings = 0
        nv = self.nvsol[e]
        for k in range(nv - 1):
            a = self.vsol[e, k]
            b = self.vsol[e, k + 1]
            ab = b - a
            t = ti.min(ti.max((qq - a).dot(ab) / ab.dot(ab), 0.0), 1.0)
            c = a + t * ab
            d2 = (qq - c).dot(qq - c)
            if d2 < best:
                best = d2
                cbest = c
                nseg = ti.Vector([-ab[1], ab[0]]).normalized()
            if (a[1] > qq[1]) != (b[1] > qq[1]):
                rc = a[0] + (qq[1] - a[1]) * ab[0] / ab[1]
                if qq[0] < rc:
                    crossings += 1
        pn = p
        dist = ti.sqrt(best)
        inside = (crossings % 2) == 1
        d_signed = -dist if inside else dist
        if d_signed < self.margin:
            n_out = nseg
            if dist > 1e-7:
                n_out = (qq - cbest) / dist
                if inside:
                    n_out = -n_out
            qn = qq + (self.margin - d_signed) * n_out
            ql = ti.Vector([qn[0] * er[0], qn[0] * er[1], qn[1]])
            pn = self.from_local(ql, e, s)
        # floor plane
        fz = self.floor[e] + self.margin
        if pn[2] < fz:
            pn[2] = fz
            pn[0] = x_prev[0] + (pn[0] - x_prev[0]) * (1.0 - self.friction)
            pn[1] = x_prev[1] + (pn[1] - x_prev[1]) * (1.0 - self.friction)
        for b in range(self.nbox[e]):
            loc = pn - self.box_c[e, b]
            hb = self.box_h[e, b] + self.margin
            if ti.abs(loc[0]) < hb[0] and ti.abs(loc[1]) < hb[1] and ti.abs(loc[2]) < hb[2]:
                pen = hb - ti.abs(loc)
                ax = 0
                if pen[1] < pen[ax]:
                    ax = 1
                if pen[2] < pen[ax]:
                    ax = 2
                sgn = 1.0 if loc[ax] >= 0.0 else -1.0
                loc[ax] = sgn * hb[ax]
                pn = self.box_c[e, b] + loc
                for a2 in ti.static(range(3)):
                    if a2 != ax:
                        pn[a2] = x_prev[a2] + (pn[a2] - x_prev[a2]) * (1.0 - self.friction)
        return pn

    @ti.func
    def project(self, p, x_prev, st: ti.i32, e: ti.i32, s: ti.i32):
        pn = p
        d = 1e3
        nw = ti.Vector([0.0, 0.0, 1.0])
        if st == IN_CUP:
            pn, d, nw = self.project_cavity(p, e, s)
        else:
            pn = self.project_outside(p, x_prev, e, s)
        return pn, d, nw

    # ================================================================== substep kernels
    @ti.kernel
    def _substep(self, s: ti.i32, dt: ti.f32):
        """One substep ("full" pair loops: its parallel loops must be top level)."""
        self.substep_body(s, dt)

    @ti.kernel
    def _advance(self, poses: ti.types.ndarray(dtype=ti.f32, ndim=4), n: ti.i32, dt: ti.f32,
                 out: ti.types.ndarray(dtype=ti.f32, ndim=2)):
        """A whole step in one launch ("half" pair loops, all serial): pose upload, n substeps
        and the reduction.  A launch from Python costs ~0.1 ms here, as much as a pair pass."""
        self.upload_poses_body(poses)
        ti.loop_config(serialize=True)
        for k in range(n):
            self.substep_body(k, dt)
        self.reduce_body(out)

    @ti.func
    def substep_body(self, s: ti.i32, dt: ti.f32):
        P = ti.static(self.P)
        inv_c = ti.Vector([1.0 / self.cell_size, 1.0 / self.cell_yz, 1.0 / self.cell_yz])
        # ---- 1. predict + project + cell key; has anything moved far since the last rebuild?
        half_skin2 = ti.static((0.5 * self.skin) ** 2)
        ti.loop_config(serialize=ti.static(self.half))
        for i in range(self.N):
            st = self.state[i]
            e = i // P
            self.key[i] = -1
            if st != INACTIVE:
                p = self.pos[i]
                if st != FROZEN:
                    v = self.vel[i]
                    v[2] -= GRAVITY * dt
                    p = self.pos[i] + dt * v
                    self.pp0[i] = p
                    p, d, nw = self.project(p, self.pos[i], st, e, s + 1)
                    self.bd[i] = d
                    self.bn[i] = nw
                self.pA[i] = p
                self.key[i] = self.hash_key(ti.cast(ti.floor(p * inv_c), ti.i32), e)
                dw = p - self.pbw[i]
                if dw.dot(dw) > half_skin2:
                    self.moved_w[e] = 1  # benign race: every writer stores the same value
                if st != IN_CUP:
                    self.moved_c[e] = 1
                else:
                    dl = self.to_local(p, e, s + 1) - self.pbl[i]
                    if dl.dot(dl) > half_skin2:
                        self.moved_c[e] = 1
        # ---- 2. which envs rebuild their candidate lists; counting sort into hashed cells
        ti.loop_config(serialize=True)
        for _ in range(1):
            any_rb = 0
            for e in range(self.num_envs):
                rb = self.force_rebuild[e] | (self.moved_w[e] & self.moved_c[e])
                self.rebuild[e] = rb
                any_rb |= rb
                self.force_rebuild[e] = 0
                self.moved_w[e] = 0
                self.moved_c[e] = 0
            self.any_rebuild[None] = any_rb
        if ti.static(self.is_cpu):
            # Serial on CPU: cheap at these sizes and makes neighbour order (so every float sum)
            # deterministic run to run.
            ti.loop_config(serialize=True)
            for _ in range(1):
                if self.any_rebuild[None]:
                    for i in range(self.N):
                        k = self.key[i]
                        if k >= 0:
                            self.count[k] += 1
                    acc = 0
                    for c in range(self.table_size):
                        self.start[c] = acc
                        self.cursor[c] = acc
                        acc += self.count[c]
                        self.count[c] = 0
                    self.start[self.table_size] = acc
                    if ti.static(self.half):
                        for e in range(self.num_envs):
                            if self.rebuild[e]:
                                kpe = self.keys_per_env
                                self.num_rows[e] = self.start[(e + 1) * kpe] - self.start[e * kpe]
                    for i in range(self.N):
                        k = self.key[i]
                        if k >= 0:
                            c = self.cursor[k]
                            self.sorted[c] = i
                            self.spos[c] = self.pA[i]
                            self.cursor[k] += 1
        else:
            for i in range(self.N):
                k = self.key[i]
                if k >= 0:
                    ti.atomic_add(self.count[k], 1)
            for b in range(self.nblocks):
                acc = 0
                for c in range(b * self.block, ti.min((b + 1) * self.block, self.table_size)):
                    self.start[c] = acc
                    acc += self.count[c]
                self.blocksum[b] = acc
            ti.loop_config(serialize=True)
            for _ in range(1):
                acc = 0
                for b in range(self.nblocks):
                    t = self.blocksum[b]
                    self.blocksum[b] = acc
                    acc += t
                self.start[self.table_size] = acc
            for c in range(self.table_size):
                self.start[c] += self.blocksum[c // self.block]
                self.cursor[c] = self.start[c]
                self.count[c] = 0
            for i in range(self.N):
                k = self.key[i]
                if k >= 0:
                    idx = ti.atomic_add(self.cursor[k], 1)
                    self.sorted[idx] = i
                    self.spos[idx] = self.pA[i]
        # ---- 3. candidate lists of the rebuilt envs.  Its own loop: fused with the next one,
        #         LLVM compiled both into code 2-3x slower than the two loops apart (measured).
        ti.loop_config(serialize=ti.static(self.half))
        for c in range(self.N):
            # In cell order: consecutive particles scan overlapping rows (cache friendly).
            n_act = self.start[self.table_size]
            i = self.sorted[ti.max(ti.min(c, n_act - 1), 0)]
            st = self.state[i]
            e = i // P
            if c < n_act and self.rebuild[e] and st != INACTIVE:
                self.pbw[i] = self.pA[i]
                self.pbl[i] = self.to_local(self.pA[i], e, s + 1)
                if ti.static(self.half):
                    # Row k of the particle: its rank in cell order within its env.  Its
                    # list holds only particles later in that order (each pair once).
                    k = e * P + c - self.start[e * self.keys_per_env]
                    self.row_particle[k] = i
                    self.search(k, i, e, self.pA[i], inv_c, c + 1, st == FROZEN)
                elif st != FROZEN:
                    self.search(i, i, e, self.pA[i], inv_c, 0, False)
        if ti.static(self.half):
            self.half_pair_passes(s, dt)
        else:
            # ---- 4. neighbour lists (candidates within h) + first lambda
            for i in range(self.N):
                st = self.state[i]
                self.nbc[i] = 0
                self.lam[i] = 0.0
                if st == IN_CUP or st == SPILLED:
                    pi = self.pA[i]
                    cnt = 0
                    for n in range(self.vbc[i]):
                        j = self.vb[i, n]
                        dv = pi - self.pA[j]
                        self.nb[i, cnt] = j  # branch-free append: slot cnt is rewritten
                        cnt = ti.min(cnt + ti.cast(dv.dot(dv) < self.h * self.h, ti.i32),
                                     self.max_nb - 1)
                    self.nbc[i] = cnt
                    # First lambda only needs i's own list: same loop (one launch less).
                    self.lam[i] = self.compute_lambda(i, self.pA)
            # ---- 5. Jacobi iterations
            for it in ti.static(range(self.iters)):
                src = ti.static(self.bufs[it % 2])
                dst = ti.static(self.bufs[(it + 1) % 2])
                if ti.static(it > 0):
                    for i in range(self.N):
                        st = self.state[i]
                        if st == IN_CUP or st == SPILLED:
                            self.lam[i] = self.compute_lambda(i, src)
                for i in range(self.N):
                    st = self.state[i]
                    if st == IN_CUP or st == SPILLED:
                        e = i // P
                        pi = src[i]
                        li = self.lam[i]
                        dp = ti.Vector([0.0, 0.0, 0.0])
                        for n in range(self.nbc[i]):
                            j = self.nb[i, n]
                            dv = pi - src[j]
                            r2 = dv.dot(dv)
                            if r2 < self.h * self.h and r2 > 1e-14:
                                scorr = self.s_corr(self.w_poly(r2))
                                dp += (li + self.lam[j] + scorr) * self.grad_spiky(dv, ti.sqrt(r2))
                        pn = self.apply_correction(i, st, pi, dp, li, s)
                        dst[i] = pn
                        if ti.static(it == self.iters - 1):
                            self.finish(i, st, e, pn, s, dt)
                    elif st == FROZEN:
                        dst[i] = src[i]
                        if ti.static(it == self.iters - 1):
                            self.vtmp[i] = ti.Vector([0.0, 0.0, 0.0])
            pf = ti.static(self.bufs[self.iters % 2])
            # ---- 6. velocity, impulses on the cup, spill + freeze bookkeeping: fused into the
            #         last iteration above (it only touches particle i), see finish()
            # ---- 7. XSPH viscosity and commit
            for i in range(self.N):
                st = self.state[i]
                if st != INACTIVE:
                    vi = self.vtmp[i]
                    acc = ti.Vector([0.0, 0.0, 0.0])
                    curl = ti.Vector([0.0, 0.0, 0.0])
                    if st == IN_CUP or st == SPILLED:
                        pi = pf[i]
                        for n in range(self.nbc[i]):
                            j = self.nb[i, n]
                            dv = pi - pf[j]
                            r2 = dv.dot(dv)
                            if r2 < self.h * self.h:
                                acc += (self.vtmp[j] - vi) * self.w_poly(r2)
                                if ti.static(self.vorticity > 0):
                                    if r2 > 1e-14:
                                        g = self.grad_spiky(dv, ti.sqrt(r2))
                                        # sum (v_i - v_j) x grad_i W_ij estimates +curl v
                                        curl += (vi - self.vtmp[j]).cross(g)
                    self.commit_velocity(i, st, vi, acc, curl, pf[i])
            # ---- 8. vorticity confinement (compiled only when enabled)
            if ti.static(self.vorticity > 0):
                for i in range(self.N):
                    st = self.state[i]
                    if st == IN_CUP or st == SPILLED:
                        pi = pf[i]
                        wi = self.omega[i].norm()
                        eta = ti.Vector([0.0, 0.0, 0.0])
                        for n in range(self.nbc[i]):
                            j = self.nb[i, n]
                            dv = pi - pf[j]
                            r2 = dv.dot(dv)
                            if r2 < self.h * self.h and r2 > 1e-14:
                                eta += (self.omega[j].norm() - wi) * self.grad_spiky(
                                    dv, ti.sqrt(r2))
                        self.confine_vorticity(i, eta, dt)

    @ti.func
    def half_pair_passes(self, s: ti.i32, dt: ti.f32):
        """Steps 4-8 of a substep with "half" pair loops (CPU, one thread, no pool dispatch).

        Every particle with a list is a row; an env's rows are its particles in cell order at
        the last list rebuild, and a row lists only the particles after it in that order, so
        each pair sits in one row.  Rows run in order: a row adds each pair's term to its own
        sum and the mirrored term (the sums are symmetric or antisymmetric in i, j) to the
        later particle's partial sum acc_*[j].  When row i starts, every pair it does not list
        has been added already, so its sum is complete at the end of its row, which consumes
        and zeroes acc_*[i] (a pass leaves every acc_* zero).  Frozen particles are rows that
        only scatter (their own sums are dropped) and list no other frozen particle."""
        # ---- 4. compact pair lists (candidates within h), then the first lambda
        ti.loop_config(serialize=True)
        for _ in range(1):
            cursor = 0
            for k in range(self.N):
                self.pair_start[k] = cursor
                if self.is_row(k):
                    pi = self.pA[self.row_particle[k]]
                    for n in range(self.vbc[k]):
                        j = self.vb[k, n]
                        dv = pi - self.pA[j]
                        self.pair_j[cursor] = j  # branch-free append; last slot is scratch
                        cursor = ti.min(cursor + ti.cast(dv.dot(dv) < self.h * self.h, ti.i32),
                                        self.pair_capacity - 1)
            self.pair_start[self.N] = cursor
        # ---- 5. Jacobi iterations.  The lambda pass caches each pair's gradient and s_corr
        #         for the position pass, which therefore reads no other particle's position
        #         and can update them in place (same result as two buffers); so every
        #         iteration is the same code, a runtime loop compiled once (unrolled, the
        #         kernel took 2.4x longer to compile).
        pf = ti.static(self.pA)
        for _it in range(self.iters):
            ti.loop_config(serialize=True)
            for k in range(self.N):
                if self.is_row(k):
                    i = self.row_particle[k]
                    lam = self.lambda_row(i, k, pf)
                    st = self.state[i]
                    self.lam[i] = lam if st == IN_CUP or st == SPILLED else 0.0
            ti.loop_config(serialize=True)
            for k in range(self.N):
                if self.is_row(k):
                    i = self.row_particle[k]
                    st = self.state[i]
                    li = self.lam[i]
                    dp = self.acc_v[i]
                    for p in range(self.pair_start[k], self.pair_start[k + 1]):
                        j = self.pair_j[p]
                        term = (li + self.lam[j] + self.pair_scorr[p]) * self.pair_grad[p]
                        dp += term
                        self.acc_v[j] -= term  # grad_j W_ji = -grad_i W_ij
                    self.acc_v[i] = ti.Vector([0.0, 0.0, 0.0])
                    if st == IN_CUP or st == SPILLED:
                        pf[i] = self.apply_correction(i, st, pf[i], dp, li, s)
        # ---- 6. velocity, impulses on the cup, spill + freeze bookkeeping
        ti.loop_config(serialize=True)
        for k in range(self.N):
            if self.is_row(k):
                i = self.row_particle[k]
                st = self.state[i]
                if st == IN_CUP or st == SPILLED:
                    self.finish(i, st, i // self.P, pf[i], s, dt)
                else:
                    self.vtmp[i] = ti.Vector([0.0, 0.0, 0.0])
        # ---- 7. XSPH viscosity (and the SPH curl) and commit
        ti.loop_config(serialize=True)
        for k in range(self.N):
            if self.is_row(k):
                i = self.row_particle[k]
                st = self.state[i]
                vi = self.vtmp[i]
                pi = pf[i]
                acc = self.acc_v[i]
                curl = self.acc_g[i]
                for p in range(self.pair_start[k], self.pair_start[k + 1]):
                    j = self.pair_j[p]
                    dv = pi - pf[j]
                    r2 = dv.dot(dv)
                    if r2 < self.h * self.h:
                        dvel = (self.vtmp[j] - vi) * self.w_poly(r2)
                        acc += dvel
                        self.acc_v[j] -= dvel
                        if ti.static(self.vorticity > 0):
                            if r2 > 1e-14:
                                # (v_i - v_j) x grad_i W_ij is symmetric in i, j
                                c = (vi - self.vtmp[j]).cross(self.grad_spiky(dv, ti.sqrt(r2)))
                                curl += c
                                self.acc_g[j] += c
                self.acc_v[i] = ti.Vector([0.0, 0.0, 0.0])
                self.acc_g[i] = ti.Vector([0.0, 0.0, 0.0])
                self.commit_velocity(i, st, vi, acc, curl, pf[i])
        # ---- 8. vorticity confinement (compiled only when enabled)
        if ti.static(self.vorticity > 0):
            ti.loop_config(serialize=True)
            for k in range(self.N):
                if self.is_row(k):
                    i = self.row_particle[k]
                    st = self.state[i]
                    pi = pf[i]
                    wi = self.omega[i].norm()
                    eta = self.acc_v[i]
                    for p in range(self.pair_start[k], self.pair_start[k + 1]):
                        j = self.pair_j[p]
                        dv = pi - pf[j]
                        r2 = dv.dot(dv)
                        if r2 < self.h * self.h and r2 > 1e-14:
                            c = (self.omega[j].norm() - wi) * self.grad_spiky(dv, ti.sqrt(r2))
                            eta += c
                            self.acc_v[j] += c  # both factors flip sign for j
                    self.acc_v[i] = ti.Vector([0.0, 0.0, 0.0])
                    if st == IN_CUP or st == SPILLED:
                        self.confine_vorticity(i, eta, dt)

    @ti.func
    def is_row(self, k: ti.i32) -> ti.i32:
        e = k // self.P
        return k - e * self.P < self.num_rows[e]

    @ti.func
    def lambda_row(self, i: ti.i32, k: ti.i32, buf: ti.template()) -> ti.f32:
        """Lambda of particle i (row k) from its partial sums and its pairs, which it scatters
        and whose gradient and s_corr it caches; see half_pair_passes.  Same constraint as
        compute_lambda."""
        pi = buf[i]
        rho = self.w_poly(0.0) + self.acc_rho[i]
        gsum = self.acc_g[i]
        g2 = self.acc_g2[i]
        for p in range(self.pair_start[k], self.pair_start[k + 1]):
            j = self.pair_j[p]
            dv = pi - buf[j]
            r2 = dv.dot(dv)
            w = 0.0
            g = ti.Vector([0.0, 0.0, 0.0])
            scorr = 0.0
            if r2 < self.h * self.h:
                w = self.w_poly(r2)
                if r2 > 1e-14:
                    g = self.grad_spiky(dv, ti.sqrt(r2))
                    scorr = self.s_corr(w)
            self.pair_grad[p] = g
            self.pair_scorr[p] = scorr
            gg = g.dot(g)
            rho += w
            gsum += g
            g2 += gg
            self.acc_rho[j] += w
            self.acc_g[j] -= g
            self.acc_g2[j] += gg
        self.acc_rho[i] = 0.0
        self.acc_g2[i] = 0.0
        self.acc_g[i] = ti.Vector([0.0, 0.0, 0.0])
        return self.lambda_from_sums(i, rho, gsum, g2)

    @ti.func
    def finish(self, i: ti.i32, st: ti.i32, e: ti.i32, p, s: ti.i32, dt: ti.f32):
        """Velocity, impulses on the cup, spill + freeze bookkeeping of a moving particle."""
        v = (p - self.pos[i]) / dt
        vn = v.norm()
        if vn > self.max_speed:  # safety net against rare projection spikes
            v *= self.max_speed / vn
        if st == IN_CUP:
            # Everything that moved p away from the free prediction is the cup acting
            # on the liquid (inter-particle corrections are pairwise antisymmetric and
            # central, so they cancel in the sums of force and torque).
            j_imp = self.particle_mass * (p - self.pp0[i]) / dt
            self.imp[i] += j_imp
            self.timp[i] += (p - self.poseO(s + 1, e)).cross(j_imp)
            q = self.to_local(p, e, s + 1)
            r = ti.sqrt(q[0] * q[0] + q[1] * q[1])
            hr = self.rimH[e]
            rr = self.rimR[e]
            if (q[2] > hr and r > rr) or q[2] > hr + rr or q[2] < -self.h:
                self.state[i] = SPILLED
                self.rest[i] = 0
        else:
            if v.norm() < self.rest_speed:
                self.rest[i] += 1
                if self.rest[i] >= self.rest_substeps:
                    self.state[i] = FROZEN
                    v = ti.Vector([0.0, 0.0, 0.0])
            else:
                self.rest[i] = 0
        self.vtmp[i] = v

    @ti.func
    def search(self, row: ti.i32, i: ti.i32, e: ti.i32, pi, inv_c, first_slot: ti.i32,
               skip_frozen: ti.i32):
        """Grid search: candidate list ``row`` of i (same-env particles within h + skin in
        sorted slots >= first_slot; not frozen ones if skip_frozen)."""
        R = ti.static(self.reach)
        cv = 0
        # Cells are R/2 wide in x and R in y, z; keys are row-contiguous in x (see hash_key),
        # so each (y, z) row is one or two contiguous ranges of the sorted array.  Visiting a
        # row (hash + range look-ups) costs far more than testing a candidate, so 9 coarse rows
        # beat ~21 rows of R/2 cells (measured); each row is cut to the x extent of the ball.
        lo = ti.cast(ti.floor((pi - R) * inv_c), ti.i32)
        hi = ti.cast(ti.floor((pi + R) * inv_c), ti.i32)
        for cy in range(lo[1], hi[1] + 1):
            gy = ti.max(0.0, ti.max(cy * self.cell_yz - pi[1], pi[1] - (cy + 1) * self.cell_yz))
            for cz in range(lo[2], hi[2] + 1):
                gz = ti.max(0.0, ti.max(cz * self.cell_yz - pi[2],
                                        pi[2] - (cz + 1) * self.cell_yz))
                g2 = gy * gy + gz * gz
                if g2 < R * R:
                    dx = ti.sqrt(R * R - g2)
                    xl = ti.cast(ti.floor((pi[0] - dx) * inv_c[0]), ti.i32)
                    xh = ti.cast(ti.floor((pi[0] + dx) * inv_c[0]), ti.i32)
                    base = self.row_base(cy, cz, e)
                    k0 = xl & (self.row_w - 1)
                    k1 = xh & (self.row_w - 1)
                    b0 = base + self.row_w
                    b1 = base
                    if k0 <= k1:
                        b0 = base + k1 + 1
                    else:
                        b1 = base + k1 + 1
                    cv = self.scan_range(row, i, pi, ti.max(self.start[base + k0], first_slot),
                                         self.start[b0], cv, skip_frozen)
                    cv = self.scan_range(row, i, pi, ti.max(self.start[base], first_slot),
                                         self.start[b1], cv, skip_frozen)
        self.vbc[row] = cv

    @ti.func
    def scan_range(self, row: ti.i32, i: ti.i32, pi, a: ti.i32, b: ti.i32, cv0: ti.i32,
                   skip_frozen: ti.i32) -> ti.i32:
        """Append the particles in sorted slots [a, b) within h + skin of i to its list.

        Branch-free append (the slot at the count is rewritten until a candidate is kept; the
        last slot is scratch, so a list holds at most max_vb - 1).  The slots of a row hold
        this env's cells of that (y, z) row and x range plus cells >= 5 R away that share their
        keys, which the distance test rejects; no slot is visited twice."""
        cv = cv0
        for idx in range(a, b):
            dv = pi - self.spos[idx]
            j = self.sorted[idx]
            self.vb[row, cv] = j
            keep = j != i
            if ti.static(self.half):
                keep = (skip_frozen == 0) | (self.state[j] != FROZEN)
            cv = ti.min(cv + ti.cast((dv.dot(dv) < self.reach * self.reach) & keep, ti.i32),
                        self.max_vb - 1)
        return cv

    @ti.func
    def compute_lambda(self, i: ti.i32, buf: ti.template()) -> ti.f32:
        pi = buf[i]
        rho = self.w_poly(0.0)
        gsum = ti.Vector([0.0, 0.0, 0.0])
        g2 = 0.0
        for n in range(self.nbc[i]):
            j = self.nb[i, n]
            dv = pi - buf[j]
            r2 = dv.dot(dv)
            if r2 < self.h * self.h:
                rho += self.w_poly(r2)
                if r2 > 1e-14:
                    g = self.grad_spiky(dv, ti.sqrt(r2))
                    gsum += g
                    g2 += g.dot(g)
        return self.lambda_from_sums(i, rho, gsum, g2)

    @ti.func
    def lambda_from_sums(self, i: ti.i32, rho: ti.f32, gsum, g2: ti.f32) -> ti.f32:
        """Lambda from i's neighbour sums: adds the wall's density and gradient terms."""
        rho_w = rho
        gsum_w = gsum
        if self.state[i] == IN_CUP and self.bd[i] < self.h:
            rho_w += self.table(self.psiW, self.bd[i])
            gsum_w += self.table(self.psiG, self.bd[i]) * self.bn[i]
        # Unilateral (compression-only) constraint: a free surface must not pull particles in.
        c = ti.max(rho_w - 1.0, 0.0)
        return -c / (gsum_w.dot(gsum_w) + g2 + self.eps)

    @ti.func
    def apply_correction(self, i: ti.i32, st: ti.i32, p, dp_pairs, li: ti.f32, s: ti.i32):
        """Position of liquid particle i after its correction: the pairs' part plus the wall's,
        capped, then projected to the boundary (bd / bn updated)."""
        dp = dp_pairs
        if st == IN_CUP and self.bd[i] < self.h:
            dp += li * self.table(self.psiG, self.bd[i]) * self.bn[i]
        dl = dp.norm()
        if dl > self.max_dp:
            dp *= self.max_dp / dl
        pn, d, nw = self.project(p + dp, self.pos[i], st, i // self.P, s + 1)
        self.bd[i] = d
        self.bn[i] = nw
        return pn

    @ti.func
    def commit_velocity(self, i: ti.i32, st: ti.i32, v, xsph_sum, curl, p):
        """End of a substep for particle i: XSPH-smoothed velocity, SPH curl, position."""
        vi = v
        if st == IN_CUP or st == SPILLED:
            if ti.static(self.vorticity > 0):
                self.omega[i] = curl
            vi += self.xsph * xsph_sum
        elif ti.static(self.vorticity > 0):
            self.omega[i] = ti.Vector([0.0, 0.0, 0.0])
        self.vel[i] = vi
        self.pos[i] = p

    @ti.func
    def confine_vorticity(self, i: ti.i32, eta, dt: ti.f32):
        en = eta.norm()
        if en > 1e-9:
            self.vel[i] += dt * self.vorticity * (eta / en).cross(self.omega[i])

    @ti.kernel
    def _mark_rebuild(self, envs: ti.types.ndarray(dtype=ti.i32, ndim=1)):
        for k in range(envs.shape[0]):
            self.force_rebuild[envs[k]] = 1

    def _force_rebuild(self, envs: Any = None) -> None:
        """Rebuild the candidate lists of ``envs`` (default all) at the next substep.

        Besides keeping the lists valid after positions are overwritten, this makes a run
        resumed from :meth:`state_dict` bit-identical to the original: the neighbour order
        (so the float rounding of every sum) depends on when the lists were last built."""
        idx = np.arange(self.num_envs) if envs is None else np.asarray(envs)
        self._mark_rebuild(idx.astype(np.int32))

    # ================================================================== per-step small kernels
    # On CPU, handing a parallel loop to Taichi's thread pool costs more than these loops' work
    # for a few envs: they run serially on the calling thread then.
    @ti.kernel
    def _upload_poses(self, poses: ti.types.ndarray(dtype=ti.f32, ndim=4)):
        self.upload_poses_body(poses)

    @ti.func
    def upload_poses_body(self, poses: ti.template()):
        ti.loop_config(serialize=ti.static(self.serial_small_loops))
        for s, e in ti.ndrange(poses.shape[0], poses.shape[1]):
            m = ti.Matrix.zero(ti.f32, 3, 4)
            for a, b in ti.static(ti.ndrange(3, 4)):
                m[a, b] = poses[s, e, a, b]
            self.poseT[s, e] = m

    @ti.kernel
    def _reduce(self, out: ti.types.ndarray(dtype=ti.f32, ndim=2)):
        self.reduce_body(out)

    @ti.func
    def reduce_body(self, out: ti.template()):
        ti.loop_config(serialize=ti.static(self.serial_small_loops))
        for e in range(self.num_envs):
            f = ti.Vector([0.0, 0.0, 0.0])
            tq = ti.Vector([0.0, 0.0, 0.0])
            vmax = 0.0
            n_in = 0
            n_sp = 0
            n_act = 0
            n_falling = 0
            for k in range(self.P):
                i = e * self.P + k
                st = self.state[i]
                f += self.imp[i]
                tq += self.timp[i]
                self.imp[i] = ti.Vector([0.0, 0.0, 0.0])
                self.timp[i] = ti.Vector([0.0, 0.0, 0.0])
                if st != INACTIVE:
                    n_act += 1
                    if st == IN_CUP:
                        n_in += 1
                    else:
                        n_sp += 1
                    if st != FROZEN:
                        vmax = ti.max(vmax, self.vel[i].norm())
                    if st == SPILLED:
                        n_falling += 1
            for a in ti.static(range(3)):
                out[e, a] = f[a]
                out[e, 3 + a] = tq[a]
            out[e, 6] = vmax
            out[e, 7] = n_in
            out[e, 8] = n_sp
            out[e, 9] = n_act
            out[e, 10] = n_falling

    def _collect(self, duration: float | None) -> None:
        out = self._out.astype(np.float64)
        if duration is not None and duration > 0:
            # Force/torque ON THE CUP = minus the impulse the cup gave the liquid, per second.
            self._wrench = -out[:, :6] / duration
        else:
            self._wrench = np.zeros((self.num_envs, 6))
        self._vmax = float(out[:, 6].max()) if len(out) else 0.0
        self._counts = out[:, 7:10].round().astype(np.int64)
        self._num_falling = int(out[:, 10].sum().round())

    # ================================================================== public API
    def set_cavities(self, cavity: CupCavity | Sequence[CupCavity],
                     cavity_offset: float | ArrayLike = 0.0) -> None:
        """Swap in other cups (one per env) without reallocating or recompiling anything.

        The new geometry must fit the capacities reserved at construction (particles per env,
        see ``particle_capacity``; polyline points, see ``profile_capacity``). Call ``reset``
        afterwards: the particles of the old cups are not carried over.
        """
        E = self.num_envs
        cavities = [cavity] * E if isinstance(cavity, CupCavity) else list(cavity)
        if len(cavities) != E or not all(isinstance(c, CupCavity) for c in cavities):
            raise ValueError(f"need a CupCavity or a list of {E} CupCavity objects, got "
                             f"{len(cavities)} items")
        for k, c in enumerate(cavities):
            if c.min_radius / self.spacing < 3.0:
                raise ValueError(f"particle_spacing={self.spacing} m is too coarse for cavity "
                                 f"{k} (min radius {c.min_radius} m): need at least 3 particles "
                                 "across the radius")
        offsets = self._per_env(cavity_offset, E, "cavity_offset")
        base = np.where(offsets > 0, offsets, np.array([c.wall_thickness for c in cavities]))
        nvin, nsol = self.vin.shape[1], self.vsol.shape[1]
        vin = np.zeros((E, nvin, 2), np.float32)
        sol = np.zeros((E, nsol, 2), np.float32)
        nv_in = np.zeros(E, np.int32)
        nv_sol = np.zeros(E, np.int32)
        for e, c in enumerate(cavities):
            a, b = c.inner_polyline(), c.solid_polyline(float(base[e]))
            if len(a) > nvin or len(b) > nsol:
                raise ValueError(f"cavity {e} has {len(a)}/{len(b)} profile points, more than "
                                 f"the {nvin}/{nsol} reserved (raise profile_capacity)")
            vin[e, : len(a)] = a
            sol[e, : len(b)] = b
            nv_in[e], nv_sol[e] = len(a), len(b)
        self.cavities = cavities
        self.cavity_offset = offsets
        self.base_thickness = base
        self._reach = np.array([
            math.hypot(c.max_radius + c.wall_thickness, abs(off) + c.rim_height)
            for c, off in zip(cavities, offsets)
        ])
        self.offset.from_numpy(offsets.astype(np.float32))
        self.rimH.from_numpy(np.array([c.rim_height for c in cavities], np.float32))
        self.rimR.from_numpy(np.array([c.rim_radius for c in cavities], np.float32))
        self.nvin.from_numpy(nv_in)
        self.nvsol.from_numpy(nv_sol)
        self.vin.from_numpy(vin)
        self.vsol.from_numpy(sol)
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
            fills = self._per_env(fill_height, len(envs), "fill_height")
        self._check_fill(fills, envs)
        if self._prev_pose is None:
            if env_idx is not None and len(envs) != E:
                raise ValueError("the first reset() must cover all envs (env_idx=None)")
            self._prev_pose = np.zeros((E, 7), np.float32)
            pos = np.zeros((self.N, 3), np.float32)
            vel = np.zeros((self.N, 3), np.float32)
            state = np.zeros(self.N, np.int32)
            rest = np.zeros(self.N, np.int32)
        else:
            pos, vel = self.pos.to_numpy(), self.vel.to_numpy()
            state, rest = self.state.to_numpy(), self.rest.to_numpy()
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
            self._prev_pose[e] = pose32[k]
        self.pos.from_numpy(pos)
        self.vel.from_numpy(vel)
        self.state.from_numpy(state)
        self.rest.from_numpy(rest)
        self._force_rebuild(envs)
        self._reduce(self._out)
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
            return
        n = self._num_substeps(poses, dt)
        self.last_num_substeps = n
        prev = self._prev_pose.astype(np.float64)
        alphas = np.arange(n + 1) / n
        S, E = self.max_substeps, self.num_envs
        rots = np.zeros((S + 1, E, 3, 3), np.float32)
        orig = np.zeros((S + 1, E, 3), np.float32)
        for k, a in enumerate(alphas):
            q = slerp(prev[:, 3:], poses[:, 3:], a)
            rots[k] = quat_to_matrix(q)
            orig[k] = (1.0 - a) * prev[:, :3] + a * poses[:, :3]
        rots[n + 1:] = rots[n]
        orig[n + 1:] = orig[n]
        pose_mats = np.ascontiguousarray(np.concatenate([rots, orig[..., None]], axis=-1))
        h = dt / n
        if self.half:
            self._advance(pose_mats, n, h, self._out)
        else:
            self._upload_poses(pose_mats)
            for k in range(n):
                self._substep(k, h)
            self._reduce(self._out)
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

    def positions(self) -> NDArray[np.float32]:
        """(num_envs, P, 3) world positions (m); inactive slots are NaN."""
        pos = self.pos.to_numpy().reshape(self.num_envs, self.P, 3)
        st = self.state.to_numpy().reshape(self.num_envs, self.P)
        pos[st == INACTIVE] = np.nan
        return pos

    def velocities(self) -> NDArray[np.float32]:
        """(num_envs, P, 3) world velocities (m/s); inactive slots are NaN."""
        vel = self.vel.to_numpy().reshape(self.num_envs, self.P, 3)
        st = self.state.to_numpy().reshape(self.num_envs, self.P)
        vel[st == INACTIVE] = np.nan
        return vel

    def particle_states(self) -> NDArray[np.int32]:
        """(num_envs, P) ints: 0 inactive, 1 in cup, 2 spilled, 3 spilled and frozen."""
        return self.state.to_numpy().reshape(self.num_envs, self.P)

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
        floor = self._per_env(floor_height, E, "floor_height")
        c = np.zeros((E, self.max_boxes, 3), np.float32)
        hh = np.zeros((E, self.max_boxes, 3), np.float32)
        c[:, : b.shape[1]] = b[:, :, :3]
        hh[:, : b.shape[1]] = b[:, :, 3:]
        self.box_c.from_numpy(c)
        self.box_h.from_numpy(hh)
        self.nbox.from_numpy(np.full(E, b.shape[1], np.int32))
        self.floor.from_numpy(floor.astype(np.float32))

    def state_dict(self) -> dict[str, NDArray]:
        if self._prev_pose is None:
            raise RuntimeError("state_dict() called before reset()")
        self._force_rebuild()  # so that resuming from this state matches going on from here
        st = self.state.to_numpy()
        E, P = self.num_envs, self.P
        return {
            "positions": self.pos.to_numpy().reshape(E, P, 3),
            "velocities": self.vel.to_numpy().reshape(E, P, 3),
            "active": (st != INACTIVE).reshape(E, P),
            "spilled": ((st == SPILLED) | (st == FROZEN)).reshape(E, P),
            "frozen": (st == FROZEN).reshape(E, P),
            "rest_steps": self.rest.to_numpy().astype(np.int32).reshape(E, P),
            "prev_pose": self._prev_pose.copy(),
            "max_speed": np.array([self._vmax], np.float32),
            "wrench": self._wrench.astype(np.float32),
            "still_time": np.array([self._still_time], np.float32),
            "still_pose": (self._prev_pose if self._still_pose is None
                           else self._still_pose).astype(np.float32),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        E, P = self.num_envs, self.P
        shapes = {"positions": (E, P, 3), "velocities": (E, P, 3), "active": (E, P),
                  "spilled": (E, P), "frozen": (E, P), "rest_steps": (E, P),
                  "prev_pose": (E, 7), "max_speed": (1,), "wrench": (E, 6),
                  "still_time": (1,), "still_pose": (E, 7)}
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
        self.pos.from_numpy(arrs["positions"].astype(np.float32).reshape(-1, 3))
        self.vel.from_numpy(arrs["velocities"].astype(np.float32).reshape(-1, 3))
        self.state.from_numpy(st.reshape(-1))
        self.rest.from_numpy(arrs["rest_steps"].astype(np.int32).reshape(-1))
        self._prev_pose = arrs["prev_pose"].astype(np.float32)
        self._force_rebuild()
        self._reduce(self._out)
        self._collect(None)
        self._vmax = float(np.float32(arrs["max_speed"][0]))
        self._wrench = arrs["wrench"].astype(np.float64)
        self._still_time = float(np.asarray(state["still_time"]).reshape(-1)[0])
        self._still_pose = np.asarray(state["still_pose"], np.float64).reshape(E, 7)
