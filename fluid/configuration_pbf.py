"""Settings of the Position Based Fluids scheme (``fluid.pbf.PBFFluid``), validated."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from .configuration import WATER_VISCOSITY, LiquidConfig

# The s_corr exponent is compiled into the kernels (``constraints.py``: (W / W(dq))^4).
SCORR_EXPONENT = 4
# Where the density constraint's gradients are taken: at the current Jacobi iterate (Macklin
# & Mueller's projection) or at the substep's start positions x^n (SHAKE).
CONSTRAINT_GRADIENTS = ("iterate", "start")
# What each Jacobi iteration does to the lambdas before the position pass: nothing (the
# paper), or a Shepard average over the kernel (only the density error's smooth part moves
# particles).
LAMBDA_SMOOTHING = ("none", "shepard")


@dataclass(frozen=True)
class PBFConfig(LiquidConfig):
    """Macklin & Mueller's (2013) position-based fluid; the fields of :class:`LiquidConfig`
    with PBF's defaults (kernel radius 2 s, XSPH 0.01), plus the projection's knobs."""

    scheme: ClassVar[str] = "pbf"

    solver_iterations: int = 3
    """Jacobi iterations of the density constraint per substep (>= 1)."""
    relaxation: float = 0.05
    """Constraint-force-mixing epsilon of eq. (11) as a fraction of the rest-lattice sum
    |grad C|^2 (>= 0; scale free, so the same value works at any spacing)."""
    scorr_k: float = 0.1
    """Tensile-instability term k of eq. (13), as a fraction of the rest-lattice lambda
    scale 1 / G0 (>= 0; 0 turns it off)."""
    scorr_dq: float = 0.2
    """dq of eq. (13) as a fraction of the kernel radius h, in (0, 1)."""
    scorr_n: int = SCORR_EXPONENT
    """Exponent n of eq. (13); the kernels implement n = 4 only."""
    constraint_gradients: str = "iterate"
    """Where grad_k C_i of eqs. (8), (11) and (14) is taken: "iterate", at the current Jacobi
    iterate x* (the paper's closest-point projection), or "start", at the substep's start
    positions x^n, the direction SHAKE (Ryckaert, Ciccotti & Berendsen 1977) moves along.
    The closest-point projection removes some of the motion along the constraint surface each
    substep; with scorr_k 0, "start" measures 15-55% less damping of the first slosh mode at
    the same cost, but that liquid heats up at rest, and a small scorr_k that keeps it calm
    stiffens it again (``docs/liquid.md``).  C_i itself is always evaluated at the iterate."""

    lambda_smoothing: str = "none"
    """"none": lambda_i of eq. (11) goes into eq. (14) as it is; "shepard": each iteration
    first replaces it by its kernel average (W~(0) lambda_i + sum_j W~_ij lambda_j) /
    (W~(0) + sum_j W~_ij), so that the correction follows the smooth part of the density
    error, not its particle-scale part.  With scorr_k 0 it brings the first slosh mode and
    the steady surface tilt onto theory at 1.1x PBF's cost, but not its damping
    (``docs/liquid.md``)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.viscosity != WATER_VISCOSITY:  # PBF's XSPH is numerical, not a viscosity
            raise ValueError(
                'PBFConfig.viscosity is modelled by scheme="wcsph"; with "pbf" the valid value '
                f"is water's {WATER_VISCOSITY} m^2/s, got {self.viscosity!r}")
        self._check_int("solver_iterations", low=1)
        self._check_choice("constraint_gradients", CONSTRAINT_GRADIENTS)
        self._check_choice("lambda_smoothing", LAMBDA_SMOOTHING)
        self._check_real("relaxation", low=0.0)
        self._check_real("scorr_k", low=0.0)
        self._check_real("scorr_dq", low=0.0, high=1.0, low_open=True, high_open=True)
        if self.scorr_n != SCORR_EXPONENT:
            self._fail("scorr_n", f"{SCORR_EXPONENT} (the exponent compiled into the kernels)")
