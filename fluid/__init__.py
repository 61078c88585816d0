"""fluid: batched particle liquids (PBF and WCSPH) for liquid carried in moving cups.

Standalone (numpy + Taichi; no SAPIEN/ManiSkill imports).  SI units throughout: metres,
seconds, kilograms, newtons.  Poses are ``(x, y, z, qw, qx, qy, qz)`` in the world frame (SAPIEN
convention); numpy arrays or torch tensors are accepted.

Quick start::

    import fluid
    cav = fluid.CupCavity.cylinder(radius=0.035, height=0.10, wall_thickness=0.003)
    sim = fluid.Liquid(cav, num_envs=4, fill_height=0.06, particle_spacing=0.005,
                       device="cpu", cavity_offset=0.004)   # scheme=None: DEFAULT_SCHEME
    sim.reset(cup_poses)                 # (num_envs, 7)
    sim.step(cup_poses_next, dt=0.01)    # cup moves linearly / slerp between the two poses
    sim.spilled_fraction(), sim.cup_wrench(), sim.liquid_mass(), sim.positions()

Schemes
    ``SCHEMES`` = ("pbf", "wcsph"), ``DEFAULT_SCHEME`` = "wcsph".  Each scheme is a config
    dataclass (validated on construction, one-line ValueErrors) and a solver class sharing the
    host API of ``solver.LiquidSolver``:

    ========  =================================  ====================================
    scheme    config                             solver
    ========  =================================  ====================================
    "pbf"     ``configuration_pbf.PBFConfig``     ``pbf.PBFFluid`` (Macklin & Mueller 2013)
    "wcsph"   ``configuration_wcsph.WCSPHConfig`` ``wcsph.WCSPHFluid`` (Monaghan; delta-SPH)
    ========  =================================  ====================================

    ``Liquid(cavity, ..., scheme=None, config=None, **overrides)`` builds one; ``overrides``
    are fields of the scheme's config (``Liquid(cav, scheme="wcsph", sound_speed=8.0)``), and
    an unknown scheme or field is a ValueError that lists the valid ones.  The solver classes
    take the same arguments.  ``import fluid`` alone loads no Taichi: the names, the configs
    and ``CupCavity`` are cheap; a solver class loads Taichi on first use.

Geometry
    ``CupCavity.cylinder(radius, height, wall_thickness)`` or
    ``CupCavity.from_profile(radii, heights, wall_thickness)``: inner profile, heights strictly
    increasing from 0 (inner floor) to the rim.  The cavity frame has z along the cup axis and its
    origin on the inner floor; ``cavity_offset`` is the inner floor's z in the cup body frame (the
    body origin is at the outer bottom, so it is also the base thickness; if <= 0 the base is
    ``wall_thickness`` thick).  The outer wall is the inner profile offset radially by
    ``wall_thickness``.  Boundaries use exact signed distances to the revolved polyline.

Solver (``PBFFluid``; ``WCSPHFluid`` differs where ``wcsph.py`` says)
    * Liquid: rho = 1000 kg/m^3, particle mass = rho * spacing^3, kernel radius h = 2 * spacing
      (``smoothing_ratio``; 2.4 for "wcsph"), poly6 density / spiky gradient
      kernels normalised by the rest-lattice sum, compression-only density constraint,
      ``solver_iterations`` = 3 Jacobi iterations, relaxation epsilon = 0.05 x the
      rest-lattice sum |grad C|^2, tensile term
      s_corr = -k (W(r)/W(0.2 h))^4 / G0 with k = 0.1 (G0 = rest-lattice sum |grad C|^2, which
      makes k scale free; the raw-SI k = 0.1 of the paper would be meaningless at h = 1 cm), XSPH
      viscosity c = 0.01, vorticity confinement off by default (``vorticity_epsilon``).
    * Walls: liquid in the cup is kept half a spacing inside the open cavity; the wall's missing
      density is added analytically (tabulated virtual-lattice half space, nearest wall only), so
      the settled free surface sits at volume / cross-section (within ~4 %).
    * Spill: a particle above the rim and outside the rim radius (or more than one rim radius
      above the rim) is flagged spilled for good; spilled particles collide with the outside of
      the cup, the floor plane and obstacle boxes (``set_obstacles``), with friction 0.5, and are
      frozen after ``rest_substeps`` = 30 substeps below ``rest_speed`` = 0.03 m/s.
    * Substeps per ``step``: max(dt / ``max_substep_dt`` (1/300 s), wall travel / (spacing/2),
      liquid CFL max|v| dt / (spacing/2)), capped at ``max_substeps`` = 64.  The count is shared by
      all envs (one batched kernel), so a fast env refines time stepping for all.
    * ``cup_wrench()``: force (N) and torque (N m, about the cup body origin, world axes) that the
      liquid exerts on the cup, averaged over the last step: minus the sum over in-cup particles
      of m * (position correction away from the free prediction) / dt_substep, i.e. the impulses of
      the wall projections and wall density term (inter-particle corrections cancel pairwise).
      A static cup gives -m g z.
    * ``liquid_mass()`` = in-cup particles x particle mass; ``spilled_fraction()`` = spilled /
      active; ``positions()`` is (num_envs, P, 3) with NaN in inactive slots; P is fixed at
      construction from the largest env (``capacity_fill_height`` reserves more).
    * ``state_dict()`` / ``load_state_dict()``: float32/bool/int32 arrays, exact restore.
    * Taichi is initialised once per process (``device`` "cpu" -> ti.cpu, "cuda" -> ti.cuda);
      a runtime already initialised on another arch raises ValueError.  CPU runs are
      deterministic (serial counting sort); CUDA uses atomics and is not bit-reproducible.
    * ``pair_loops``: "half" (CPU default) evaluates each neighbour pair once on one thread, a
      whole ``step`` in one launch; "full" (CUDA default, also allowed on CPU) sums every
      particle's neighbours in parallel loops.  Same physics up to float rounding (test).
"""

from typing import TYPE_CHECKING, Any

from .cavity import CupCavity
from .configuration import WATER_VISCOSITY, LiquidConfig
from .configuration_pbf import PBFConfig
from .configuration_wcsph import WCSPHConfig
from .pose import axis_angle_quat, quat_to_matrix, slerp
from .schemes import DEFAULT_SCHEME, SCHEMES, Liquid, config_class, solver_class

if TYPE_CHECKING:
    from .pbf import PBFFluid
    from .solver import LiquidSolver
    from .wcsph import WCSPHFluid

# The solver classes import Taichi (about a second, and a banner on stdout): loaded on first use.
_LAZY = {"LiquidSolver": ".solver", "PBFFluid": ".pbf", "WCSPHFluid": ".wcsph"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["DEFAULT_SCHEME", "SCHEMES", "WATER_VISCOSITY", "CupCavity", "Liquid", "LiquidConfig",
           "LiquidSolver", "PBFConfig", "PBFFluid", "WCSPHConfig", "WCSPHFluid",
           "axis_angle_quat", "config_class", "quat_to_matrix", "slerp", "solver_class"]
