"""Solver constants derived from a scheme's config (plain Python, SI units).

Every Taichi module of the solver reads its compile-time constants from one
:class:`SolverParams`.  They are Python floats and ints, so the Taichi functions fold them into
the kernels as constants (an expression such as ``prm.h2 - r2`` subtracts a float32 variable from
a constant; nothing here is a field).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ._sph import lattice_constants
from .configuration import LiquidConfig
from .configuration_pbf import PBFConfig
from .configuration_wcsph import WCSPHConfig

GRAVITY = 9.81  # m/s^2, along -z of the world frame


@dataclass(frozen=True)
class _SchemeTerms:
    """The scheme-specific inputs of :meth:`SolverParams.build`.  Every layout compiles the
    fields of both schemes, but each reads only its own; the other scheme's get neutral
    values (no s_corr, no pressure, no viscosity)."""

    solver_iterations: int = 0
    relaxation: float = 0.0
    scorr_k: float = 0.0
    scorr_dq: float = 0.2  # only a non-zero W(dq) to divide by when scorr_k = 0
    start_gradients: bool = False  # PBF's constraint gradients at x^n (SHAKE)
    smooth_lambda: bool = False  # PBF's lambdas averaged over the kernel before eq. (14)
    sound_speed: float = 0.0
    artificial_viscosity: float = 0.0
    viscosity: float = 0.0
    density_mode: str = "summation"  # PBF projects onto the summed density
    density_diffusion: float = 0.0
    density_resync: str = "off"


def _scheme_terms(config: LiquidConfig) -> _SchemeTerms:
    if isinstance(config, PBFConfig):
        return _SchemeTerms(solver_iterations=int(config.solver_iterations),
                            relaxation=float(config.relaxation), scorr_k=float(config.scorr_k),
                            scorr_dq=float(config.scorr_dq),
                            start_gradients=config.constraint_gradients == "start",
                            smooth_lambda=config.lambda_smoothing == "shepard")
    if isinstance(config, WCSPHConfig):
        return _SchemeTerms(sound_speed=float(config.sound_speed),
                            artificial_viscosity=config.effective_artificial_viscosity,
                            viscosity=float(config.viscosity), density_mode=config.density_mode,
                            density_diffusion=config.effective_density_diffusion,
                            density_resync=config.effective_density_resync)
    raise ValueError(f"config must be a PBFConfig or a WCSPHConfig, got {type(config).__name__}")


def _list_length(smoothing_ratio: float) -> int:
    """A neighbour list's room: 1.5x the rest lattice's sites within h, a power of two (64 at
    PBF's h = 2 s, 128 at WCSPH's 2.4 s, whose compressed floor layers pass 64)."""
    return 1 << math.ceil(math.log2(1.5 * 4.0 / 3.0 * math.pi * smoothing_ratio**3))


@dataclass(frozen=True)
class SolverParams:
    """Constants of one solver instance (see ``configuration*.py`` for the settings)."""

    # ---- sizes
    num_envs: int  # E
    particles_per_env: int  # P; particle i belongs to env i // P
    num_particles: int  # N = E * P
    max_substeps: int  # substeps per step are capped at this (and pose slots sized by it)
    solver_iterations: int  # Jacobi iterations per substep (scheme "pbf")
    scheme: str  # "pbf" (position projection) or "wcsph" (pressure force, layout_wcsph.py)
    sound_speed: float  # c (m/s) of the "wcsph" equation of state
    artificial_viscosity: float  # Monaghan's alpha ("wcsph")
    viscosity: float  # kinematic viscosity nu (m^2/s) of the laminar term ("wcsph"; 0: off)
    density_mode: str  # "summation" or "continuity" (integrated, delta-SPH; "wcsph" only)
    density_diffusion: float  # delta of the delta-SPH density diffusion ("continuity")
    density_resync: str  # "cup_mean" or "off" ("continuity", ``WCSPHConfig.density_resync``)
    pair_loops: str  # "half" or "full" (see layout_half.py / layout_full.py)
    is_cpu: bool
    serial_small_loops: bool  # per-env loops run serially (CPU, few envs: no pool dispatch)
    # ---- particles and SPH kernels (Macklin & Mueller 2013 eq. (2), (8))
    spacing: float  # s (m), rest particle spacing
    h: float  # kernel radius (m)
    h2: float  # h^2 (m^2)
    particle_mass: float  # rho_0 s^3 (kg)
    lattice_sum: float  # S0 = sum_j W(x_j) over the rest lattice (1/m^3); W~ = W / S0
    lattice_grad2: float  # G0 = sum_j |grad W~(x_j)|^2 over the rest lattice (1/m^2)
    c_poly6: float  # W~(r) = c_poly6 (h^2 - r^2)^3 (poly6 over S0)
    c_spiky: float  # grad W~(d) = -c_spiky (h - r)^2 d / r (spiky over S0)
    # ---- solver (eq. (11), (13), (16), (17))
    relaxation_eps: float  # epsilon of eq. (11) (1/m^2)
    scorr_coef: float  # -k / G0 of the artificial pressure, eq. (13)
    scorr_w_dq: float  # W~(dq) of eq. (13)
    start_gradients: bool  # grad C at the substep's start positions x^n (SHAKE), not at x*
    smooth_lambda: bool  # lambda_i replaced by its Shepard kernel average before eq. (14)
    xsph: float  # XSPH coefficient c of eq. (17)
    vorticity: float  # confinement epsilon of eq. (16) (m/s); 0 compiles it out
    margin: float  # particle centres keep this far from every surface (m)
    max_dp: float  # cap on one iteration's position correction (m)
    friction: float  # fraction of the tangential displacement removed on outside contacts
    rest_speed: float  # spilled particles slower than this (m/s) ...
    rest_substeps: int  # ... for this many substeps in a row are frozen
    max_speed: float  # m/s, velocity clamp against rare projection spikes
    # ---- wall density term (tabulated over the wall distance d in [0, h])
    wall_table_size: int
    # ---- neighbour search (neighbours.py)
    max_neighbours: int  # per-particle neighbour list length ("full") / mean pair budget
    max_candidates: int  # Verlet candidate list length
    skin: float  # Verlet skin (m): lists hold pairs within h + skin
    reach: float  # h + skin (m)
    cell_size_x: float  # grid cell size along x (m); keys are row-contiguous in x
    cell_size_yz: float  # grid cell size along y and z (m)
    row_width: int  # cells per key row along x (power of two)
    rows_yz: int  # key rows along y and along z (power of two)
    keys_per_env: int
    num_keys: int  # E * keys_per_env
    scan_block: int  # block size of the parallel prefix sum ("full" on CUDA)
    num_scan_blocks: int
    max_boxes: int  # obstacle boxes per env

    @staticmethod
    def build(config: LiquidConfig, *, num_envs: int, particles_per_env: int, pair_loops: str,
              is_cpu: bool, rest_density: float) -> SolverParams:
        """The constants of a solver for ``config`` (its ``pair_loops`` already resolved)."""
        scheme = _scheme_terms(config)
        s = float(config.particle_spacing)
        h = config.smoothing_ratio * s
        s0, g0 = lattice_constants(s, h)
        c_poly6 = 315.0 / (64.0 * math.pi * h**9) / s0
        # Verlet candidate lists: every same-env particle within h + skin at the last rebuild.
        # While no particle has moved more than skin / 2 since (in the world or, when the whole
        # env is in its cup, in the cup frame), they hold every pair within h, so a substep
        # only filters them instead of searching the grid.
        skin = 0.25 * h
        reach = h + skin
        # A candidate list has room for 1.5x the rest lattice's sites within the reach (a power
        # of two): compressed or splashing liquid packs more, and a full list drops pairs.
        lattice_sites = 4.0 / 3.0 * math.pi * (reach / s) ** 3
        max_candidates = 1 << math.ceil(math.log2(1.5 * lattice_sites))
        # Grid keys: cells wrap modulo row_width in x and rows_yz in y and z (powers of two),
        # one block of row_width * rows_yz^2 slots per env.  Cells that share a key are 8 cells
        # (8 reach) apart in y or z or 16 half cells in x, so the distance test alone rejects
        # them and a search needs no cell check.
        row_width, rows_yz = 16, 8
        keys_per_env = row_width * rows_yz**2
        num_keys = num_envs * keys_per_env
        return SolverParams(
            num_envs=num_envs,
            particles_per_env=particles_per_env,
            num_particles=num_envs * particles_per_env,
            max_substeps=int(config.max_substeps),
            solver_iterations=scheme.solver_iterations,
            scheme=config.scheme,
            sound_speed=scheme.sound_speed,
            artificial_viscosity=scheme.artificial_viscosity,
            viscosity=scheme.viscosity,
            density_mode=scheme.density_mode,
            density_diffusion=scheme.density_diffusion,
            density_resync=scheme.density_resync,
            pair_loops=pair_loops,
            is_cpu=is_cpu,
            serial_small_loops=is_cpu and num_envs <= 8,
            spacing=s,
            h=h,
            h2=h * h,
            particle_mass=rest_density * s**3,
            lattice_sum=s0,
            lattice_grad2=g0,
            c_poly6=c_poly6,
            c_spiky=45.0 / (math.pi * h**6) / s0,
            relaxation_eps=scheme.relaxation * g0,
            # s_corr = -k (W(r)/W(dq))^n / G0: 1/G0 is the |lambda| of a unit density error in
            # the rest lattice, so k is scale free (in raw SI units the paper's k = 0.1 has no
            # effect at h = 1 cm, or in the rho_0 form scales with h^-6).
            scorr_coef=-scheme.scorr_k / g0,
            start_gradients=scheme.start_gradients,
            smooth_lambda=scheme.smooth_lambda,
            scorr_w_dq=c_poly6 * (h * h - (scheme.scorr_dq * h) ** 2) ** 3,
            xsph=float(config.xsph_viscosity),
            vorticity=float(config.vorticity_epsilon),
            margin=0.5 * s,
            max_dp=0.5 * s,  # robustness under hard shakes
            friction=0.5,
            rest_speed=float(config.rest_speed),
            rest_substeps=int(config.rest_substeps),
            max_speed=10.0,  # far above robot-induced liquid speeds
            wall_table_size=64,
            max_neighbours=_list_length(config.smoothing_ratio),
            max_candidates=max_candidates,
            skin=skin,
            reach=reach,
            cell_size_x=0.5 * reach,
            cell_size_yz=reach,  # fewer (y, z) rows to visit per particle
            row_width=row_width,
            rows_yz=rows_yz,
            keys_per_env=keys_per_env,
            num_keys=num_keys,
            scan_block=256,
            num_scan_blocks=(num_keys + 255) // 256,
            max_boxes=int(config.max_boxes),
        )
