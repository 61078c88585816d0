"""Exact convex collision of a cup: the wall cut into sectors and z-bands, the base, the handle.

Collision is a set of convex parts, each written to its own OBJ file: SAPIEN/PhysX hulls every
file it is given, so one file of concatenated wall pieces would become a single solid that fills
the cavity. The wall is cut into ``COLLISION_SECTORS`` angular sectors times a few z-bands; each
part is the hull of the sector's inner chord corners and points on the outer arc, which is an exact
convex piece of the wall except for the inner chord sagitta (< 1 mm, checked).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from fmb_tasks.assets.cup_profile import (
    CAN_NECK_FRACTION,
    _cyl,
    _handle_rings,
    inner_radius_at,
    outer_radius_at,
)

if TYPE_CHECKING:
    from fmb_tasks.assets.cup_params import CupParams

# Collision layout. 20 sectors keep the inner chord sagitta r * (1 - cos(pi / 20)) below 0.46 mm
# for any valid radius while the total part count stays <= 64 (fast CPU physics).
COLLISION_SECTORS = 20
# Outer-arc samples per sector (4 sub-chords -> outer sagitta ~0.03 mm, hull hugs the real wall).
_OUTER_ARC_POINTS = 5
# z-levels per band used for the outer surface where the profile is curved.
_CURVED_Z_LEVELS = 5
_BASE_ARC_POINTS = 4 * COLLISION_SECTORS
HANDLE_SEGMENTS = 6
_HANDLE_RING_POINTS = 10
MAX_COLLISION_PARTS = 64
# Curved bands (wine belly) get their inner chord pushed outward so that the total protrusion into
# the cavity is about this much; the push is capped at 40 % of the wall so mid-wall stays covered.
_TARGET_INTRUSION = 0.0006
_MAX_INTRUSION = 0.0009
_MAX_INNER_PUSH_FRACTION = 0.4


@dataclass(frozen=True)
class _Band:
    z0: float
    z1: float
    inner_push: float  # inner chord moved outward by this much (curved bands only), m
    intrusion: float  # worst protrusion of the hull into the cavity, m
    outer_levels: int  # z-levels sampled on the outer surface


def _band_edges(p: CupParams) -> list[float]:
    if p.family == "can":
        return [p.base_thickness, p.height * (1.0 - CAN_NECK_FRACTION), p.height]
    if p.belly > 0.0:
        # Constant curvature: equal bands give equal chord error; 3 x 20 + base = 61 parts.
        return list(np.linspace(p.base_thickness, p.height, 4))
    # Linear profiles are represented exactly by one band.
    return [p.base_thickness, p.height]


def _wall_bands(p: CupParams) -> list[_Band]:
    """Wall z-bands with their inner push and worst-case cavity intrusion."""
    cos_half = math.cos(math.pi / COLLISION_SECTORS)
    edges = _band_edges(p)
    bands = []
    for z0, z1 in zip(edges[:-1], edges[1:], strict=True):
        zs = np.linspace(z0, z1, 65)
        r = inner_radius_at(p, zs)
        r0, r1 = float(r[0]), float(r[-1])
        r_chord = r0 + (r1 - r0) * (zs - z0) / (z1 - z0)
        # How far the true inner profile bulges outward beyond the straight z-chord.
        z_dev = max(0.0, float(np.max(r - r_chord)))
        # Planar inner face: along the sector bisector it sits at (r_chord + push) * cos_half.
        intrusion0 = float(np.max(r - r_chord * cos_half))
        push = min(max(0.0, intrusion0 - _TARGET_INTRUSION), z_dev,
                   _MAX_INNER_PUSH_FRACTION * p.wall_thickness)
        intrusion = float(np.max(r - (r_chord + push) * cos_half))
        outer = outer_radius_at(p, zs)
        o_chord = outer[0] + (outer[-1] - outer[0]) * (zs - z0) / (z1 - z0)
        curved = float(np.max(np.abs(outer - o_chord))) > 1e-7
        bands.append(_Band(z0, z1, push, intrusion, _CURVED_Z_LEVELS if curved else 2))
    return bands


def collision_part_points(p: CupParams) -> list[tuple[str, np.ndarray]]:
    """(role, points) for every convex collision part; role in {"wall", "base", "handle"}."""
    parts: list[tuple[str, np.ndarray]] = []
    d_theta = 2.0 * np.pi / COLLISION_SECTORS
    for band in _wall_bands(p):
        z_out = np.linspace(band.z0, band.z1, band.outer_levels)
        r_in = inner_radius_at(p, np.array([band.z0, band.z1])) + band.inner_push
        for j in range(COLLISION_SECTORS):
            t0 = j * d_theta
            # Inner side: only the arc end points (chord); inner arc points would make the hull
            # reach across the concave inner surface.
            inner = _cyl(r_in[:, None], np.array([t0, t0 + d_theta])[None, :],
                         np.array([band.z0, band.z1])[:, None])
            thetas = np.linspace(t0, t0 + d_theta, _OUTER_ARC_POINTS)
            outer = _cyl(outer_radius_at(p, z_out)[:, None], thetas[None, :], z_out[:, None])
            parts.append(("wall", np.concatenate([inner, outer])))
    # Base: one prism (disk) under the whole cavity, from the outer bottom to the inner floor.
    z_base = np.linspace(0.0, p.base_thickness, 3 if p.belly > 0.0 else 2)
    thetas = np.linspace(0.0, 2.0 * np.pi, _BASE_ARC_POINTS, endpoint=False)
    parts.append(("base", _cyl(outer_radius_at(p, z_base)[:, None], thetas[None, :],
                               z_base[:, None])))
    if p.handle:
        rings, _ = _handle_rings(p, np.linspace(0.0, np.pi, HANDLE_SEGMENTS + 1),
                                 _HANDLE_RING_POINTS)
        for k in range(HANDLE_SEGMENTS):
            parts.append(("handle", np.concatenate([rings[k], rings[k + 1]])))
    return parts
