"""Position Based Fluids (Macklin & Mueller 2013, "Position Based Fluids", SIGGRAPH).

:class:`PBFFluid` is the ``"pbf"`` scheme: liquid incompressibility as a position constraint,
solved by Jacobi iterations after an explicit prediction (Algorithm 1 of the paper; equation
numbers below are the paper's).  With kernels normalised by the rest-lattice sum S0
(W~ = W / S0, ``constraints.py``):

* prediction: v* = v + dt g, x* = x + dt v*, projected onto the cup and obstacles;
* density constraint (1)-(2): C_i = sum_j W~_ij + Psi~(d_i) - 1 (poly6 W, Psi~ the missing
  density behind the nearest wall), compression only (C_i = max(C_i, 0));
* lambda (11): lambda_i = -C_i / (sum_k |grad_k C_i|^2 + eps), spiky gradients,
  eps = ``relaxation`` x G0 (G0 = the rest-lattice sum |grad C|^2);
* the gradients grad_k C_i of (8), (11) and (14) are taken at the Jacobi iterate x*
  (``constraint_gradients="iterate"``, the paper's closest-point projection) or at the
  substep's start positions x^n (``"start"``: SHAKE, Ryckaert et al. 1977, which moves along
  the constraint directions of x^n and so removes far less of the motion along the
  constraint surface, ``docs/liquid.md``); C_i is always taken at x*;
* with ``lambda_smoothing="shepard"`` each iteration then replaces lambda_i by its kernel
  average (W~(0) lambda_i + sum_j W~_ij lambda_j) / (W~(0) + sum_j W~_ij) before (14);
* position correction (12)-(14): Delta p_i = sum_j (lambda_i + lambda_j + s_corr) grad W~_ij,
  s_corr = -k (W~_ij / W~(dq))^4 / G0 (``scorr_k``, ``scorr_dq``; k scale free through G0);
* velocity v = (x* - x) / dt, then XSPH (17): v_i += c sum_j (v_j - v_i) W~_ij
  (``xsph_viscosity``) and, if ``vorticity_epsilon`` > 0, vorticity confinement (15)-(16).

Time-step rule: each ``step`` of length dt runs n substeps of dt / n, the same n for all envs,
n = max(ceil(dt / ``max_substep_dt``), ceil(wall travel / (s / 2)),
ceil(max|v| dt / (s / 2)), 1) capped at ``max_substeps``: the substep cap (1/300 s) keeps
gravity's compression per substep small, and neither a wall nor the liquid moves more than half
a spacing per substep.  Each substep runs ``solver_iterations`` (3) Jacobi iterations.

Pair loops: ``layout_half.py`` (CPU: each pair once, one serial launch per step) or
``layout_full.py`` (every particle sums all its neighbours in parallel loops, the GPU way).
"""

from __future__ import annotations

from typing import ClassVar

from .configuration import WATER_VISCOSITY
from .configuration_pbf import PBFConfig
from .layout_full import FullPairLoops
from .layout_half import HalfPairLoops
from .solver import LiquidSolver
from .substep import SubstepLoops

__all__ = ["WATER_VISCOSITY", "PBFConfig", "PBFFluid"]


class PBFFluid(LiquidSolver):
    """Batched PBF liquid in one cup per environment.

    Takes :class:`~fluid.solver.LiquidSolver`'s arguments; the scheme's settings are a
    :class:`~fluid.configuration_pbf.PBFConfig` (``config=``) or its fields as keyword
    overrides, e.g. ``PBFFluid(cavity, fill_height=0.06, solver_iterations=4)``.
    """

    scheme: ClassVar[str] = "pbf"
    config_class: ClassVar[type[PBFConfig]] = PBFConfig
    config: PBFConfig

    def _layout(self) -> type[SubstepLoops]:
        return HalfPairLoops if self.half else FullPairLoops

    @property
    def iters(self) -> int:
        """Jacobi iterations per substep."""
        return self.params.solver_iterations

    @property
    def scorr_n(self) -> int:
        return int(self.config.scorr_n)
