"""The revolved profile of a cup: outer and inner radius along the axis, exact volumes, and
the beer mug handle's centreline.

Cup frame: origin at the centre of the outer bottom, z up, the axis of revolution is z.
All lengths are metres, masses kilograms, volumes cubic metres.

Geometry model
--------------
Every cup is a revolved profile. The outer radius ``R(z)`` (0 <= z <= height) is piecewise
polynomial of degree <= 2 (linear taper, a parabolic belly for the stemless wine glass, a conical
neck for the can); the inner radius is ``r(z) = R(z) - wall_thickness`` above the inner floor at
``z = base_thickness``. Because ``r`` is piecewise quadratic, ``pi * r**2`` is piecewise quartic and
a 3-point Gauss-Legendre rule integrates cavity volumes exactly.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from fmb_tasks.assets.cup_params import CupParams

# Handle tube radius (11 mm thick handle, like a typical glass beer mug).
HANDLE_TUBE_RADIUS = 0.0055
# Handle attachment heights as fractions of the cup height (top attach below the rim so the tube
# never pokes above it, bottom attach above the base).
HANDLE_TOP_FRACTION = 0.82
HANDLE_BOTTOM_FRACTION = 0.2
# Can neck: the top 10 % of the height is a cone from bottom_radius down to top_radius.
CAN_NECK_FRACTION = 0.1

# 3-point Gauss-Legendre nodes/weights on [-1, 1]: exact for polynomials up to degree 5.
_GL_X = np.array([-math.sqrt(3.0 / 5.0), 0.0, math.sqrt(3.0 / 5.0)])
_GL_W = np.array([5.0 / 9.0, 8.0 / 9.0, 5.0 / 9.0])


def _outer_pieces(p: CupParams) -> list[tuple[float, float]]:
    """z-intervals on which R(z) is a single polynomial (quadratures / bands never cross kinks)."""
    if p.family == "can":
        neck_z = p.height * (1.0 - CAN_NECK_FRACTION)
        return [(0.0, neck_z), (neck_z, p.height)]
    return [(0.0, p.height)]


def outer_radius_at(p: CupParams, z: np.ndarray | float) -> np.ndarray:
    """Outer radius R(z) in m, for 0 <= z <= height (clipped outside)."""
    z = np.clip(np.asarray(z, dtype=float), 0.0, p.height)
    if p.family == "can":
        # Straight body, then a conical neck narrowing to top_radius (real cans' lid is smaller).
        neck_z = p.height * (1.0 - CAN_NECK_FRACTION)
        s = np.clip((z - neck_z) / (p.height - neck_z), 0.0, 1.0)
        return p.bottom_radius + (p.top_radius - p.bottom_radius) * s
    t = z / p.height
    radius = p.bottom_radius + (p.top_radius - p.bottom_radius) * t
    if p.belly > 0.0:
        # Parabolic bump: the smoothest (constant-curvature) bump that vanishes at base and rim,
        # which also minimises the chord error of the convex collision bands.
        radius = radius + 4.0 * p.belly * t * (1.0 - t)
    return radius


def inner_radius_at(p: CupParams, z: np.ndarray | float) -> np.ndarray:
    """Inner (cavity) radius r(z) = R(z) - wall_thickness, meaningful for z >= base_thickness."""
    return outer_radius_at(p, z) - p.wall_thickness


def max_outer_radius(p: CupParams) -> float:
    """Largest outer radius of the body (handle excluded), analytic for the belly case."""
    candidates = [p.top_radius, p.bottom_radius]
    if p.belly > 0.0:
        # d/dt [rb + (rt - rb) t + 4 b t (1 - t)] = 0  ->  t* = 0.5 + (rt - rb) / (8 b)
        t_star = 0.5 + (p.top_radius - p.bottom_radius) / (8.0 * p.belly)
        if 0.0 <= t_star <= 1.0:
            candidates.append(float(outer_radius_at(p, t_star * p.height)))
    return max(candidates)


def _integrate_pi_r2(p: CupParams, z0: float, z1: float, inner: bool) -> float:
    """Exact integral of pi * radius(z)^2 over [z0, z1] (piecewise-quadratic radius)."""
    total = 0.0
    for a, b in _outer_pieces(p):
        lo, hi = max(a, z0), min(b, z1)
        if hi <= lo:
            continue
        zs = 0.5 * (hi - lo) * _GL_X + 0.5 * (hi + lo)
        radius = inner_radius_at(p, zs) if inner else outer_radius_at(p, zs)
        total += 0.5 * (hi - lo) * float(np.sum(_GL_W * np.pi * radius**2))
    return total


def _cyl(r: np.ndarray | float, theta: np.ndarray | float, z: np.ndarray | float) -> np.ndarray:
    r, theta, z = np.broadcast_arrays(np.asarray(r, float), np.asarray(theta, float),
                                      np.asarray(z, float))
    return np.stack([r * np.cos(theta), r * np.sin(theta), z], axis=-1).reshape(-1, 3)


def _handle_path(p: CupParams, phis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Handle centreline points and unit tangents for phi in [0, pi] (top attach -> bottom).

    The centreline starts and ends in the middle of the wall (x = R - wall / 2) so the tube is
    welded into the wall without ever reaching the cavity, and bulges out in +x so that the tube's
    outer surface reaches handle_size beyond the wall.
    """
    w = p.wall_thickness
    z_top = p.height * HANDLE_TOP_FRACTION
    z_bot = p.height * HANDLE_BOTTOM_FRACTION
    x_top = float(outer_radius_at(p, z_top)) - 0.5 * w
    x_bot = float(outer_radius_at(p, z_bot)) - 0.5 * w
    reach = p.handle_size - HANDLE_TUBE_RADIUS + 0.5 * w
    zc, half = 0.5 * (z_top + z_bot), 0.5 * (z_top - z_bot)

    def point(phi: np.ndarray) -> np.ndarray:
        x = x_top + (x_bot - x_top) * phi / np.pi + reach * np.sin(phi)
        return np.stack([x, np.zeros_like(phi), zc + half * np.cos(phi)], axis=-1)

    eps = 1e-6
    tangent = point(phis + eps) - point(phis - eps)
    tangent /= np.linalg.norm(tangent, axis=-1, keepdims=True)
    return point(phis), tangent


def _handle_rings(p: CupParams, phis: np.ndarray, n_ring: int) -> tuple[np.ndarray, np.ndarray]:
    """Circular tube cross-sections (len(phis), n_ring, 3) perpendicular to the centreline."""
    centres, tangents = _handle_path(p, phis)
    e1 = np.array([0.0, 1.0, 0.0])  # the path lies in the xz-plane, so y is always normal to it
    e2 = np.cross(tangents, e1)
    e2 /= np.linalg.norm(e2, axis=-1, keepdims=True)
    alpha = np.linspace(0.0, 2.0 * np.pi, n_ring, endpoint=False)
    offsets = (np.cos(alpha)[None, :, None] * e1[None, None, :]
               + np.sin(alpha)[None, :, None] * e2[:, None, :])
    return centres[:, None, :] + HANDLE_TUBE_RADIUS * offsets, centres


def _handle_length(p: CupParams) -> float:
    phis = np.linspace(0.0, np.pi, 257)
    centres, _ = _handle_path(p, phis)
    return float(np.sum(np.linalg.norm(np.diff(centres, axis=0), axis=-1)))


def _z_samples(p: CupParams, z0: float, z1: float, n: int) -> np.ndarray:
    """n samples on [z0, z1] that always include the profile kinks (can neck)."""
    zs = [np.linspace(z0, z1, n)]
    for a, b in _outer_pieces(p):
        for z in (a, b):
            if z0 < z < z1:
                zs.append(np.array([z]))
    return np.unique(np.concatenate(zs))
