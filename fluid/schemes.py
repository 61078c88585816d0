"""The liquid schemes by name, and :func:`Liquid`, which builds one.

Imports no Taichi: ``DEFAULT_SCHEME``, ``SCHEMES`` and the config classes are cheap to read
(a CLI can check a scheme name at parse time); a scheme's solver module, which compiles Taichi
kernels, is imported when :func:`Liquid` or :func:`solver_class` first needs it.
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from numpy.typing import ArrayLike

from .cavity import CupCavity
from .configuration import LiquidConfig
from .configuration_pbf import PBFConfig
from .configuration_wcsph import WCSPHConfig

if TYPE_CHECKING:
    from .solver import LiquidSolver

DEFAULT_SCHEME = "wcsph"
# name -> (config class, solver module, solver class name)
_REGISTRY: dict[str, tuple[type[LiquidConfig], str, str]] = {
    "pbf": (PBFConfig, ".pbf", "PBFFluid"),
    "wcsph": (WCSPHConfig, ".wcsph", "WCSPHFluid"),
}
SCHEMES: tuple[str, ...] = tuple(_REGISTRY)


def _check_scheme(scheme: str) -> None:
    if scheme not in _REGISTRY:
        raise ValueError(f"scheme must be one of {SCHEMES}, got {scheme!r}")


def config_class(scheme: str) -> type[LiquidConfig]:
    """The config dataclass of ``scheme``."""
    _check_scheme(scheme)
    return _REGISTRY[scheme][0]


def solver_class(scheme: str) -> type[LiquidSolver]:
    """The solver class of ``scheme`` (imports its module, and so Taichi)."""
    _check_scheme(scheme)
    _, module, name = _REGISTRY[scheme]
    return getattr(importlib.import_module(module, __package__), name)


def Liquid(  # capitalised: a factory that stands for the solver classes it builds
    cavity: CupCavity | Sequence[CupCavity],
    num_envs: int = 1,
    fill_height: float | ArrayLike = 0.06,
    particle_spacing: float | None = None,
    device: str = "cpu",
    cavity_offset: float | ArrayLike = 0.0,
    *,
    scheme: str | None = None,
    config: LiquidConfig | None = None,
    capacity_fill_height: float | ArrayLike | None = None,
    **overrides: Any,
) -> LiquidSolver:
    """A liquid solver of ``scheme`` (None: ``config``'s scheme, else ``DEFAULT_SCHEME``).

    The other arguments are those of :class:`~fluid.solver.LiquidSolver`: ``config`` is the
    scheme's config (None: its defaults) and ``overrides`` replace fields of it, e.g.
    ``Liquid(cavity, fill_height=0.06, solver_iterations=4)``.  An unknown scheme, or an
    override the scheme's config does not have, is a ValueError listing the valid names.
    """
    if scheme is None:
        scheme = config.scheme if config is not None and config.scheme else DEFAULT_SCHEME
    cls = solver_class(scheme)
    return cls(cavity, num_envs, fill_height, particle_spacing, device, cavity_offset,
               capacity_fill_height=capacity_fill_height, config=config, **overrides)
