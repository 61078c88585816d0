"""Settings of the weakly compressible SPH scheme (``fluid.wcsph.WCSPHFluid``), validated."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from .configuration import LiquidConfig

DENSITY_MODES = ("continuity", "summation")
# Monaghan's alpha per density mode: summation's surface layer needs more to settle.
DEFAULT_ARTIFICIAL_VISCOSITY = {"continuity": 0.01, "summation": 0.04}
DEFAULT_DENSITY_DIFFUSION = 0.1  # delta of "continuity", times the kernel radius
DENSITY_RESYNCS = ("cup_mean", "off")


@dataclass(frozen=True)
class WCSPHConfig(LiquidConfig):
    """Weakly compressible SPH: the fields of :class:`LiquidConfig` with WCSPH's defaults,
    plus the equation of state, the viscosities and the density's evaluation.

    Defaults that differ from PBF's: kernel radius 2.4 s (WCSPH's slosh damping is the particle
    disorder's shear dissipation, which a wider kernel smooths: 2.4 brings the first mode's
    damping ratio in a 3.5 / 7 cm cylinder from 0.054 to 0.047, at more pairs per particle; 2.8
    boils over, ``docs/liquid.md``) and no XSPH (the artificial viscosity does its job, and
    XSPH at WCSPH's ~4x more substeps would double the slosh damping).

    ``viscosity`` (the liquid's nu, water's by default) is applied as Morris et al.'s (1997)
    laminar term with a free-slip wall.  At the default spacing water's nu is far below the
    numerical dissipation (``artificial_viscosity`` adds about 1e-4 m^2/s), and the term is
    consistent in the bulk only: within a kernel radius of a wall or the surface the cut
    kernel misstates it, so more viscous liquids are not yet quantitative (``docs/liquid.md``).
    """

    scheme: ClassVar[str] = "wcsph"

    smoothing_ratio: float = 2.4
    xsph_viscosity: float = 0.0
    sound_speed: float = 3.1
    """c (m/s, > 0) of the equation of state p = rho_0 c^2 (rho / rho_0 - 1); the
    hydrostatic compression at depth d is g d / c^2 (7.1% at 7 cm for 3.1 m/s).  With
    ``acoustic_courant`` 0.65 it sets 4 substeps per 10 ms step at the 5 mm spacing; the
    first slosh mode stays within 1.5% of theory down to it (``docs/liquid.md``)."""
    acoustic_courant: float = 0.65
    """C of the acoustic CFL condition dt <= C h / c (h the kernel radius; in (0, 1]).
    Symplectic Euler's limit lies between 0.65 and 0.73 (the floor's density grows first)."""
    artificial_viscosity: float | None = None
    """Monaghan's alpha (>= 0): a numerical stabiliser adding about alpha c h / 10 of
    kinematic viscosity.  None: 0.01 with "continuity", 0.04 with "summation" (whose liquid
    does not settle below ~0.03)."""
    density_mode: str = "continuity"
    """"continuity": integrated from the velocity divergence with delta-SPH density diffusion,
    so the surface keeps rest density.  "summation": the kernel sum over the neighbours, which
    falls short within a kernel radius of the free surface."""
    density_diffusion: float | None = None
    """delta of the "continuity" density diffusion (>= 0; None: 0.1).  It multiplies the
    kernel radius h, twice the smoothing length that the delta-SPH papers multiply, so 0.1
    here is their 0.2.  Only with "continuity"."""
    density_resync: str | None = None
    """How the integrated density is kept on the particles' spacing ("continuity" only; None:
    "cup_mean").  The rate pass takes the rise of the pairs' kernel sum to first order, and
    under the particles' jitter that error has a sign: alone ("off") it lets the column
    compact by several percent in seconds at rest.  "cup_mean": the force pass, which sums
    the pairs' W~_ij anyway, measures each in-cup particle's actual rise against the
    predicted one, and the cup's mean of that error is added to every in-cup particle at the
    next substep.  The mean, not each particle's own error: resynced one by one, the
    tilted surface stands about 2 deg short (``docs/liquid.md``).  Spilled particles take
    their own error."""

    def __post_init__(self) -> None:
        super().__post_init__()
        self._check_real("sound_speed", low=0.0, low_open=True, unit="m/s")
        self._check_real("acoustic_courant", low=0.0, high=1.0, low_open=True)
        if self.artificial_viscosity is not None:
            self._check_real("artificial_viscosity", low=0.0, none_ok=True)
        self._check_choice("density_mode", DENSITY_MODES)
        if self.density_diffusion is not None:
            self._check_continuity_only("density_diffusion")
            self._check_real("density_diffusion", low=0.0, none_ok=True)
        if self.density_resync is not None:
            self._check_continuity_only("density_resync")
            self._check_choice("density_resync", DENSITY_RESYNCS)

    def _check_continuity_only(self, name: str) -> None:
        """A field that only the integrated density reads must stay None with "summation"."""
        if self.density_mode != "continuity":
            raise ValueError(
                f'WCSPHConfig.{name} is a setting of density_mode="continuity" (leave it None), '
                f"got {getattr(self, name)!r} with density_mode={self.density_mode!r}")

    @property
    def effective_artificial_viscosity(self) -> float:
        """alpha, the density mode's default when ``artificial_viscosity`` is None."""
        if self.artificial_viscosity is None:
            return DEFAULT_ARTIFICIAL_VISCOSITY[self.density_mode]
        return float(self.artificial_viscosity)

    @property
    def effective_density_resync(self) -> str:
        """"cup_mean" with "continuity" when ``density_resync`` is None, else "off"."""
        if self.density_resync is None:
            return "cup_mean" if self.integrates_density else "off"
        return str(self.density_resync)

    @property
    def effective_density_diffusion(self) -> float:
        """delta, 0.1 when ``density_diffusion`` is None."""
        if self.density_diffusion is None:
            return DEFAULT_DENSITY_DIFFUSION
        return float(self.density_diffusion)

    @property
    def integrates_density(self) -> bool:
        return self.density_mode == "continuity"

    def substep_cap(self) -> float:
        """The longest substep (s): ``max_substep_dt``, the acoustic CFL condition
        dt <= C h / c (``acoustic_courant`` C) and the viscous one dt <= 0.125 (h / 2)^2 / nu
        (Morris et al. 1997, smoothing length h / 2)."""
        s, ratio, nu = self.particle_spacing, self.smoothing_ratio, self.viscosity
        acoustic = self.acoustic_courant * ratio * s / self.sound_speed
        return min(float(self.max_substep_dt), acoustic,
                   0.125 * (0.5 * ratio * s) ** 2 / nu if nu > 0 else math.inf)
