"""SPH kernel constants for PBF (numpy, evaluated once per solver).

All kernels are *normalised* by the rest lattice sum ``S0 = sum_j W(|x_j|)`` of a cubic lattice of
the chosen spacing, so the density constraint reads ``C = sum_j W~ + Psi~ - 1`` with
dimensionless ``W~ = W / S0`` and gradients in 1/m.  This makes the constraint exactly zero for
the initial lattice and makes every tuning constant scale-free (independent of the spacing).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def poly6(r: NDArray[np.float64], h: float) -> NDArray[np.float64]:
    """Poly6 density kernel (1/m^3)."""
    r = np.asarray(r, float)
    w = 315.0 / (64.0 * np.pi * h**9) * np.clip(h * h - r * r, 0.0, None) ** 3
    return np.where(r < h, w, 0.0)


def spiky_grad_mag(r: NDArray[np.float64], h: float) -> NDArray[np.float64]:
    """Magnitude factor of the spiky gradient: grad W = -g(r) * x / r, g >= 0 (1/m^4)."""
    r = np.asarray(r, float)
    return np.where(r < h, 45.0 / (np.pi * h**6) * np.clip(h - r, 0.0, None) ** 2, 0.0)


def _lattice(spacing: float, h: float) -> NDArray[np.float64]:
    n = int(np.ceil(h / spacing)) + 1
    ax = np.arange(-n, n + 1) * spacing
    g = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), axis=-1).reshape(-1, 3)
    return g


def lattice_constants(spacing: float, h: float) -> tuple[float, float]:
    """Return (S0, G0): rest lattice kernel sum (1/m^3) and sum_j |grad W~_ij|^2 (1/m^2)."""
    g = _lattice(spacing, h)
    r = np.linalg.norm(g, axis=1)
    s0 = float(np.sum(poly6(r, h)))
    nz = r > 0
    gm = spiky_grad_mag(r[nz], h) / s0
    g0 = float(np.sum(gm * gm))
    return s0, g0


def wall_tables(spacing: float, h: float, s0: float, n: int = 64) -> tuple[NDArray, NDArray]:
    """Analytic-ish boundary-volume terms for a planar wall, tabulated over d in [0, h].

    The wall is represented by virtual particles continuing the fluid lattice behind it: layers at
    depths (k + 1/2) * spacing behind the wall surface, laterally aligned with the particle.  For a
    particle at distance d from the surface:
      psiW(d) = sum_b W~(x - x_b)              (density deficit filled in by the wall)
      psiG(d) = sum_b grad W~(x - x_b) . n_in   (< 0; gradient along the inward normal)
    With d = spacing / 2 the fluid lattice plus the wall reproduces the rest density exactly.
    """
    m = int(np.ceil(h / spacing)) + 1
    lat = np.arange(-m, m + 1) * spacing
    lx, ly = np.meshgrid(lat, lat, indexing="ij")
    lx, ly = lx.reshape(-1), ly.reshape(-1)
    layers = (np.arange(m + 1) + 0.5) * spacing
    ds = np.linspace(0.0, h, n + 1)
    psi_w = np.zeros(n + 1)
    psi_g = np.zeros(n + 1)
    for i, d in enumerate(ds):
        dz = d + layers[:, None]
        r = np.sqrt(lx[None, :] ** 2 + ly[None, :] ** 2 + dz**2)
        psi_w[i] = np.sum(poly6(r, h)) / s0
        with np.errstate(divide="ignore", invalid="ignore"):
            comp = np.where(r > 0, spiky_grad_mag(r, h) * dz / r, 0.0)
        psi_g[i] = -np.sum(comp) / s0
    return psi_w.astype(np.float32), psi_g.astype(np.float32)
