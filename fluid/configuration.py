"""Settings shared by every liquid scheme, as a validated dataclass (SI units).

Each scheme has its own config class (``configuration_pbf.py``, ``configuration_wcsph.py``)
that adds its knobs to :class:`LiquidConfig` and overrides the defaults it needs.  A config is
checked once, in ``__post_init__``, and every failure is a one-line ``ValueError`` that names
the field, the bad value and the valid range, so a typo in a sweep fails before Taichi compiles
anything.  Configs are frozen: a solver compiles its kernels from the config it was built
with, so changing the config afterwards could not change the solver.

This module imports no Taichi (CLIs can build and check a config before the solver loads).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar

WATER_VISCOSITY = 1.0e-6  # m^2/s, kinematic, water at 20 C
PAIR_LOOPS = ("auto", "half", "full")

_Config = TypeVar("_Config", bound="LiquidConfig")


def _is_int(value: Any) -> bool:
    # bool is an Integral too, and True is never meant as a count.
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _is_real(value: Any) -> bool:
    try:
        return not isinstance(value, (bool, str)) and math.isfinite(float(value))
    except (TypeError, ValueError):
        return False


@dataclass(frozen=True)
class LiquidConfig:
    """What every scheme's solver has.  Units: m, s, kg; ratios are dimensionless.

    Subclasses set ``scheme`` and may redeclare a field to give it their own default.
    """

    scheme: ClassVar[str] = ""

    particle_spacing: float = 0.005
    """Rest particle spacing s (m); particle mass = 1000 kg/m^3 * s^3."""
    smoothing_ratio: float = 2.0
    """Kernel radius h / s, in [1.2, 3.0]."""
    max_substep_dt: float = 1.0 / 300.0
    """Cap on the substep (s), > 0; keeps gravity's compression per substep small."""
    max_substeps: int = 64
    """Upper bound on substeps per ``step`` (>= 1).  The substep caps hold only for steps up
    to max_substeps times the capped substep; a longer step is split into max_substeps
    substeps whatever their length."""
    xsph_viscosity: float = 0.01
    """XSPH velocity smoothing c in [0, 1] (weights normalised to sum ~1; numerical, not the
    liquid's viscosity)."""
    vorticity_epsilon: float = 0.0
    """Vorticity confinement strength (m/s), >= 0; 0 (off) compiles it out.  Each liquid
    particle is accelerated by epsilon (N x omega), omega the SPH curl of the velocity and N
    the unit gradient of |omega| (Macklin & Mueller 2013, eq. 15-16), which returns rotation
    lost to XSPH and the solver's damping.  Off by default: the task's transports are slow and
    the term adds energy; it costs one extra neighbour loop."""
    viscosity: float = WATER_VISCOSITY
    """The liquid's kinematic viscosity nu (m^2/s).  Schemes without a physical viscosity term
    accept water's value only."""
    rest_speed: float = 0.03
    """Spilled particles slower than this (m/s, >= 0) ..."""
    rest_substeps: int = 30
    """... for this many consecutive substeps (>= 0) are frozen."""
    max_boxes: int = 8
    """Capacity of obstacle boxes per env (>= 0)."""
    particle_capacity: int = 0
    """Particles per env to reserve (>= 0; 0: as many as the fill needs), so that
    ``set_cavities`` can later swap in bigger cups without recompiling."""
    profile_capacity: int = 0
    """Inner-profile points to reserve per cup (>= 0; 0: as many as the cups have)."""
    pair_loops: str = "auto"
    """How the neighbour sums run.  "half" (CPU only): one thread walks the particles in
    order and evaluates each pair once, adding its term to both particles (the sums are
    symmetric or antisymmetric in i, j), so no loop is handed to the thread pool.  "full":
    every particle sums over all its neighbours in parallel loops, each pair evaluated twice
    (the GPU way).  "auto": "half" on CPU, "full" on CUDA.  Same physics up to float
    rounding."""
    sleep_after: float | None = None
    """Seconds (>= 0; None: never).  Once every cup has stood still (pose unchanged within
    ``solver.SLEEP_DISTANCE`` and ``SLEEP_ANGLE``) this long and no spilled particle is still
    moving, ``step`` holds the liquid as it is instead of integrating it: a settled liquid in a
    still cup is at rest, and what the solver would add is its numerical jitter.  Any cup
    motion wakes it at once (the physics engines' sleeping of resting bodies)."""

    # ------------------------------------------------------------------ validation
    def __post_init__(self) -> None:
        self._check_real("particle_spacing", low=0.0, low_open=True)
        self._check_real("smoothing_ratio", low=1.2, high=3.0)
        self._check_real("max_substep_dt", low=0.0, low_open=True)
        self._check_int("max_substeps", low=1)
        self._check_real("xsph_viscosity", low=0.0, high=1.0)
        self._check_real("vorticity_epsilon", low=0.0, unit="m/s")
        self._check_real("viscosity", low=0.0, unit="m^2/s",
                         what="a finite kinematic viscosity")
        self._check_real("rest_speed", low=0.0, unit="m/s")
        self._check_int("rest_substeps", low=0)
        self._check_int("max_boxes", low=0)
        self._check_int("particle_capacity", low=0)
        self._check_int("profile_capacity", low=0)
        self._check_choice("pair_loops", PAIR_LOOPS)
        if self.sleep_after is not None:
            self._check_real("sleep_after", low=0.0, unit="s", none_ok=True)

    def _fail(self, name: str, rule: str) -> None:
        raise ValueError(f"{type(self).__name__}.{name} must be {rule}, got "
                         f"{getattr(self, name)!r}")

    def _check_real(self, name: str, low: float | None = None, high: float | None = None,
                    low_open: bool = False, high_open: bool = False, unit: str = "",
                    none_ok: bool = False, what: str = "a finite number") -> None:
        value = getattr(self, name)
        parts = [what]
        if low is not None:
            parts.append(f"{'>' if low_open else '>='} {low:g}")
        if high is not None:
            parts.append(f"{'<' if high_open else '<='} {high:g}")
        rule = parts[0] + " " + " and ".join(parts[1:])
        rule += (f" ({unit})" if unit else "") + (" or None" if none_ok else "")
        if not _is_real(value):
            self._fail(name, rule)
        v = float(value)
        if low is not None and (v < low or (low_open and v == low)):
            self._fail(name, rule)
        if high is not None and (v > high or (high_open and v == high)):
            self._fail(name, rule)

    def _check_int(self, name: str, low: int) -> None:
        value = getattr(self, name)
        if not _is_int(value) or value < low:
            self._fail(name, f"an int >= {low}")

    def _check_choice(self, name: str, choices: tuple[str, ...], why: str = "") -> None:
        if getattr(self, name) not in choices:
            self._fail(name, f"one of {choices}{why}")

    # ------------------------------------------------------------------ construction
    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def with_overrides(cls: type[_Config], config: LiquidConfig | None = None,
                       **overrides: Any) -> _Config:
        """``config`` (default: ``cls()``) with the fields in ``overrides`` replaced."""
        if config is not None and not isinstance(config, cls):
            raise ValueError(f"config must be a {cls.__name__} for scheme {cls.scheme!r}, got "
                             f"a {type(config).__name__}")
        unknown = sorted(set(overrides) - set(cls.field_names()))
        if unknown:
            raise ValueError(f"{cls.__name__} (scheme {cls.scheme!r}) has no field "
                             f"{unknown[0]!r}; valid fields: {sorted(cls.field_names())}")
        if config is None:
            return cls(**overrides)
        return dataclasses.replace(config, **overrides) if overrides else config
