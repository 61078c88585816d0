"""Procedural, revolved cup assets: parameters, sampling, meshes and exact convex collision.

Everything here depends only on numpy and trimesh (no ManiSkill / SAPIEN import), so assets can be
generated, cached and inspected standalone, e.g. in a preprocessing job.

Cup frame: origin at the centre of the outer bottom, z up, the axis of revolution is z.
All lengths are metres, masses kilograms, volumes cubic metres.

Geometry model
--------------
Every cup is a revolved profile. The outer radius ``R(z)`` (0 <= z <= height) is piecewise
polynomial of degree <= 2 (linear taper, a parabolic belly for the stemless wine glass, a conical
neck for the can); the inner radius is ``r(z) = R(z) - wall_thickness`` above the inner floor at
``z = base_thickness``. Because ``r`` is piecewise quadratic, ``pi * r**2`` is piecewise quartic and
a 3-point Gauss-Legendre rule integrates cavity volumes exactly.

Collision is a set of convex parts, each written to its own OBJ file: SAPIEN/PhysX hulls every
file it is given, so one file of concatenated wall pieces would become a single solid that fills
the cavity. The wall is cut into ``COLLISION_SECTORS`` angular sectors times a few z-bands; each
part is the hull of the sector's inner chord corners and points on the outer arc, which is an exact
convex piece of the wall except for the inner chord sagitta (< 1 mm, checked).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import trimesh

from fmb_tasks.assets.cache import asset_cache_dir, build_atomically

CUP_FAMILIES: tuple[str, ...] = ("tumbler", "pint_glass", "beer_mug", "stemless_wine", "can")

# Bump whenever generated geometry changes so stale cache entries are never reused.
GEOMETRY_VERSION = 1

# Panda fingers open to 0.08 m in total; 0.038 m radius leaves ~4 mm clearance for the grasp.
MAX_OUTER_RADIUS = 0.038
# Inner radius must stay above this so the cavity can hold liquid particles and a hull.
MIN_INNER_RADIUS = 0.01
THICKNESS_RANGE = (0.001, 0.01)
HEIGHT_RANGE = (0.05, 0.2)
BELLY_RANGE = (0.0, 0.012)
HANDLE_SIZE_RANGE = (0.015, 0.05)

# Handle tube radius (11 mm thick handle, like a typical glass beer mug).
HANDLE_TUBE_RADIUS = 0.0055
# Handle attachment heights as fractions of the cup height (top attach below the rim so the tube
# never pokes above it, bottom attach above the base).
HANDLE_TOP_FRACTION = 0.82
HANDLE_BOTTOM_FRACTION = 0.2
# Can neck: the top 10 % of the height is a cone from bottom_radius down to top_radius.
CAN_NECK_FRACTION = 0.1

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

# Visual mesh resolution.
VISUAL_SEGMENTS = 48
_VISUAL_PROFILE_SAMPLES = 24
_VISUAL_RIM_SAMPLES = 9
_VISUAL_HANDLE_STEPS = 32
_VISUAL_HANDLE_RING = 16
# Cavity profile resolution handed to the fluid code.
_CAVITY_SAMPLES = 33

_DISPLAY_NAMES: dict[str, str] = {
    "tumbler": "tumbler",
    "pint_glass": "pint glass",
    "beer_mug": "beer mug",
    "stemless_wine": "stemless wine glass",
    "can": "can",
}

# Per-family sampling ranges (m). "taper" = top_radius - bottom_radius (positive: wider at top).
# The "ood" ranges strictly contain the "train" ones; ood samples are forced to have at least one
# parameter outside its train range so every ood cup is genuinely out of distribution.
Range = tuple[float, float]
CUP_PARAM_RANGES: dict[str, dict[str, dict[str, Range]]] = {
    "tumbler": {
        "train": {
            "height": (0.080, 0.100),
            "top_radius": (0.032, 0.036),
            "taper": (0.000, 0.004),
            "wall_thickness": (0.0020, 0.0030),
            "base_thickness": (0.0060, 0.0090),
        },
        "ood": {
            "height": (0.065, 0.115),
            "top_radius": (0.028, 0.038),
            "taper": (-0.002, 0.007),
            "wall_thickness": (0.0015, 0.0040),
            "base_thickness": (0.0040, 0.0100),
        },
    },
    "pint_glass": {
        "train": {
            "height": (0.130, 0.150),
            "top_radius": (0.033, 0.036),
            "taper": (0.006, 0.009),
            "wall_thickness": (0.0020, 0.0030),
            "base_thickness": (0.0050, 0.0080),
        },
        "ood": {
            "height": (0.110, 0.170),
            "top_radius": (0.030, 0.038),
            "taper": (0.004, 0.012),
            "wall_thickness": (0.0015, 0.0035),
            "base_thickness": (0.0040, 0.0100),
        },
    },
    "beer_mug": {
        "train": {
            "height": (0.100, 0.120),
            "top_radius": (0.033, 0.036),
            "taper": (-0.001, 0.001),
            "wall_thickness": (0.0040, 0.0050),
            "base_thickness": (0.0060, 0.0080),
            "handle_size": (0.025, 0.032),
        },
        "ood": {
            "height": (0.085, 0.140),
            "top_radius": (0.030, 0.038),
            "taper": (-0.003, 0.003),
            "wall_thickness": (0.0035, 0.0060),
            "base_thickness": (0.0050, 0.0100),
            "handle_size": (0.020, 0.038),
        },
    },
    "stemless_wine": {
        "train": {
            "height": (0.090, 0.110),
            "top_radius": (0.026, 0.029),
            "taper": (0.000, 0.003),
            "belly": (0.005, 0.007),
            "wall_thickness": (0.0020, 0.0025),
            "base_thickness": (0.0050, 0.0080),
        },
        "ood": {
            "height": (0.080, 0.125),
            "top_radius": (0.024, 0.031),
            "taper": (-0.002, 0.005),
            "belly": (0.003, 0.009),
            "wall_thickness": (0.0018, 0.0030),
            "base_thickness": (0.0040, 0.0090),
        },
    },
    "can": {
        "train": {
            "height": (0.110, 0.125),
            "top_radius": (0.028, 0.030),
            "taper": (-0.005, -0.003),
            "wall_thickness": (0.0012, 0.0018),
            "base_thickness": (0.0020, 0.0040),
        },
        "ood": {
            "height": (0.095, 0.160),
            "top_radius": (0.024, 0.032),
            "taper": (-0.007, -0.001),
            "wall_thickness": (0.0010, 0.0020),
            "base_thickness": (0.0015, 0.0050),
        },
    },
}
CUP_DISTRIBUTIONS: tuple[str, ...] = ("train", "ood")

# 3-point Gauss-Legendre nodes/weights on [-1, 1]: exact for polynomials up to degree 5.
_GL_X = np.array([-math.sqrt(3.0 / 5.0), 0.0, math.sqrt(3.0 / 5.0)])
_GL_W = np.array([5.0 / 9.0, 8.0 / 9.0, 5.0 / 9.0])


def _check_family(family: str) -> None:
    if family not in CUP_FAMILIES:
        raise ValueError(
            f"unknown cup family {family!r}; valid families: {', '.join(CUP_FAMILIES)}"
        )


@dataclass(frozen=True)
class CupParams:
    """Shape parameters of one revolved cup (SI units, see module docstring for the frame)."""

    family: str
    height: float  # outer height, m
    top_radius: float  # outer radius at the rim, m
    bottom_radius: float  # outer radius at the base, m (taper = top vs bottom)
    wall_thickness: float  # m (radial)
    base_thickness: float  # m
    belly: float = 0.0  # extra outer radius at mid-height (stemless wine glass), m
    handle: bool = False  # beer mug handle
    handle_size: float = 0.0  # handle outer reach from the wall, m

    def validate(self) -> None:
        """Raise ValueError (naming the valid range) if the cup is not buildable/graspable."""
        _check_family(self.family)
        for name in ("height", "top_radius", "bottom_radius", "wall_thickness",
                     "base_thickness", "belly", "handle_size"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
        lo, hi = HEIGHT_RANGE
        if not lo <= self.height <= hi:
            raise ValueError(f"height {self.height} m outside valid range [{lo}, {hi}] m")
        lo, hi = THICKNESS_RANGE
        for name in ("wall_thickness", "base_thickness"):
            value = getattr(self, name)
            if not lo <= value <= hi:
                raise ValueError(f"{name} {value} m outside valid range [{lo}, {hi}] m")
        min_outer = self.wall_thickness + MIN_INNER_RADIUS
        for name in ("top_radius", "bottom_radius"):
            value = getattr(self, name)
            if not min_outer < value <= MAX_OUTER_RADIUS:
                raise ValueError(
                    f"{name} {value} m outside valid range (wall_thickness + {MIN_INNER_RADIUS}"
                    f" = {min_outer:.4f}, {MAX_OUTER_RADIUS}] m (Panda gripper opens to 0.08 m)"
                )
        lo, hi = BELLY_RANGE
        if not lo <= self.belly <= hi:
            raise ValueError(f"belly {self.belly} m outside valid range [{lo}, {hi}] m")
        if self.belly > 0.0 and self.family != "stemless_wine":
            raise ValueError(f"belly > 0 is only valid for family 'stemless_wine', not "
                             f"{self.family!r}")
        if self.handle and self.family != "beer_mug":
            raise ValueError(f"handle=True is only valid for family 'beer_mug', not "
                             f"{self.family!r}")
        if self.handle:
            lo, hi = HANDLE_SIZE_RANGE
            if not lo <= self.handle_size <= hi:
                raise ValueError(f"handle_size {self.handle_size} m outside valid range "
                                 f"[{lo}, {hi}] m")
        elif self.handle_size != 0.0:
            raise ValueError("handle_size must be 0.0 when handle=False")
        if self.family == "can" and self.top_radius > self.bottom_radius:
            raise ValueError("a can's neck narrows: top_radius must be <= bottom_radius")
        max_r = max_outer_radius(self)
        if max_r > MAX_OUTER_RADIUS + 1e-12:
            raise ValueError(f"maximum outer radius {max_r:.4f} m (with belly) exceeds "
                             f"{MAX_OUTER_RADIUS} m (Panda gripper opens to 0.08 m)")
        intrusion = max(band.intrusion for band in _wall_bands(self))
        if intrusion > _MAX_INTRUSION:
            raise ValueError(
                f"belly {self.belly} m is too strong for height {self.height} m and wall "
                f"{self.wall_thickness} m: convex collision would protrude {intrusion * 1e3:.2f}"
                f" mm into the cavity (limit {_MAX_INTRUSION * 1e3:.1f} mm)"
            )

    def key(self) -> str:
        """Stable short hash of the parameters (and geometry version) for caching."""
        payload = {k: (round(v, 9) if isinstance(v, float) else v) for k, v in asdict(self).items()}
        payload["_version"] = GEOMETRY_VERSION
        blob = json.dumps(payload, sort_keys=True).encode()
        return hashlib.sha1(blob).hexdigest()[:12]

    def display_name(self) -> str:
        """Human name used in language instructions, e.g. "stemless wine glass"."""
        _check_family(self.family)
        return _DISPLAY_NAMES[self.family]


# --------------------------------------------------------------------------------------------
# Profile
# --------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------
# Collision layout
# --------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------
# Visual mesh
# --------------------------------------------------------------------------------------------


def _revolve(profile: np.ndarray, segments: int) -> tuple[np.ndarray, np.ndarray]:
    """Revolve an (r, z) polyline around z. Points with r == 0 collapse to a single vertex.

    The profile is traversed with the material on its left, so the outward 2D normal of a
    segment (dr, dz) is (dz, -dr); faces are oriented against that normal one by one, which is
    simpler and more robust than reasoning about index order.
    """
    thetas = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    verts: list[np.ndarray] = []
    rings: list[np.ndarray] = []
    count = 0
    for r, z in profile:
        if r < 1e-9:
            verts.append(np.array([[0.0, 0.0, z]]))
            rings.append(np.full(segments, count))
            count += 1
        else:
            verts.append(_cyl(r, thetas, z))
            rings.append(np.arange(count, count + segments))
            count += segments
    v = np.concatenate(verts)
    faces = []
    expected = []
    nxt = np.roll(np.arange(segments), -1)
    mid = thetas + np.pi / segments
    for i in range(len(profile) - 1):
        a, b = rings[i], rings[i + 1]
        tris = []
        if a[0] != a[1]:
            tris.append(np.stack([a, a[nxt], b], axis=1))
        if b[0] != b[1]:
            tris.append(np.stack([a[nxt], b[nxt], b], axis=1))
        dr, dz = profile[i + 1] - profile[i]
        n2 = np.array([dz, -dr]) / math.hypot(dr, dz)
        n3 = np.stack([n2[0] * np.cos(mid), n2[0] * np.sin(mid), np.full(segments, n2[1])], -1)
        for t in tris:
            faces.append(t)
            expected.append(n3)
    f = np.concatenate(faces)
    e = np.concatenate(expected)
    _orient(v, f, e)
    return v, f


def _orient(v: np.ndarray, f: np.ndarray, expected: np.ndarray) -> None:
    """Flip (in place) triangles whose normal points against the expected outward direction."""
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    flip = np.einsum("ij,ij->i", n, expected) < 0.0
    f[flip] = f[flip][:, ::-1]


def _z_samples(p: CupParams, z0: float, z1: float, n: int) -> np.ndarray:
    """n samples on [z0, z1] that always include the profile kinks (can neck)."""
    zs = [np.linspace(z0, z1, n)]
    for a, b in _outer_pieces(p):
        for z in (a, b):
            if z0 < z < z1:
                zs.append(np.array([z]))
    return np.unique(np.concatenate(zs))


def _visual_mesh(p: CupParams) -> tuple[np.ndarray, np.ndarray]:
    """Closed revolved body (+ handle tube). Separate patches at sharp edges give crisp normals."""
    w, b, h = p.wall_thickness, p.base_thickness, p.height
    z_rim = h - 0.5 * w  # rounded rim: half-circle of diameter w whose top is at z = height
    bottom = np.array([[0.0, 0.0], [float(outer_radius_at(p, 0.0)), 0.0]])
    z_out = _z_samples(p, 0.0, z_rim, _VISUAL_PROFILE_SAMPLES)
    outer = np.stack([outer_radius_at(p, z_out), z_out], axis=1)
    rc = float(outer_radius_at(p, z_rim)) - 0.5 * w
    psi = np.linspace(0.0, np.pi, _VISUAL_RIM_SAMPLES)[1:-1]
    rim = np.stack([rc + 0.5 * w * np.cos(psi), z_rim + 0.5 * w * np.sin(psi)], axis=1)
    z_in = _z_samples(p, b, z_rim, _VISUAL_PROFILE_SAMPLES)[::-1]
    inner = np.stack([inner_radius_at(p, z_in), z_in], axis=1)
    floor = np.array([[float(inner_radius_at(p, b)), b], [0.0, b]])
    verts, faces = [], []
    offset = 0
    for prof in (bottom, np.concatenate([outer, rim, inner]), floor):
        v, f = _revolve(prof, VISUAL_SEGMENTS)
        verts.append(v)
        faces.append(f + offset)
        offset += len(v)
    if p.handle:
        v, f = _handle_visual(p)
        verts.append(v)
        faces.append(f + offset)
    return np.concatenate(verts), np.concatenate(faces)


def _handle_visual(p: CupParams) -> tuple[np.ndarray, np.ndarray]:
    n_ring = _VISUAL_HANDLE_RING
    phis = np.linspace(0.0, np.pi, _VISUAL_HANDLE_STEPS + 1)
    rings, centres = _handle_rings(p, phis, n_ring)
    n_steps = len(phis)
    v = rings.reshape(-1, 3)
    idx = np.arange(n_steps * n_ring).reshape(n_steps, n_ring)
    nxt = np.roll(np.arange(n_ring), -1)
    faces, expected = [], []
    for k in range(n_steps - 1):
        a, c = idx[k], idx[k + 1]
        out = 0.5 * (rings[k] + rings[k + 1]) - 0.5 * (centres[k] + centres[k + 1])
        for tri in (np.stack([a, a[nxt], c], 1), np.stack([a[nxt], c[nxt], c], 1)):
            faces.append(tri)
            expected.append(out)
    # End caps (buried in the wall, but they keep the tube closed for volume/rendering sanity).
    _, tangents = _handle_path(p, phis[[0, -1]])
    cap_centres = np.stack([centres[0], centres[-1]])
    v = np.concatenate([v, cap_centres])
    for end, ring, direction in ((0, idx[0], -tangents[0]), (1, idx[-1], tangents[1])):
        centre_idx = np.full(n_ring, n_steps * n_ring + end)
        faces.append(np.stack([centre_idx, ring, ring[nxt]], 1))
        expected.append(np.tile(direction, (n_ring, 1)))
    f = np.concatenate(faces)
    _orient(v, f, np.concatenate(expected))
    return v, f


def _vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals (patches do not share vertices, so sharp edges stay sharp)."""
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    vn = np.zeros_like(v)
    for k in range(3):
        np.add.at(vn, f[:, k], fn)
    norm = np.linalg.norm(vn, axis=1, keepdims=True)
    return vn / np.maximum(norm, 1e-20)


def _write_obj(path: Path, v: np.ndarray, f: np.ndarray, normals: np.ndarray | None) -> None:
    lines = ["# generated by fmb_tasks.assets.cups"]
    lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in v]
    if normals is not None:
        lines += [f"vn {x:.6g} {y:.6g} {z:.6g}" for x, y, z in normals]
        lines += [f"f {a}//{a} {b}//{b} {c}//{c}" for a, b, c in f + 1]
    else:
        lines += [f"f {a} {b} {c}" for a, b, c in f + 1]
    path.write_text("\n".join(lines) + "\n")


# --------------------------------------------------------------------------------------------
# Sampling
# --------------------------------------------------------------------------------------------


def sample_cup_params(family: str, rng: np.random.Generator,
                      distribution: str = "train") -> CupParams:
    """Draw a valid cup of ``family`` from the "train" or "ood" parameter ranges.

    "ood" draws every parameter from its wider ood range and then guarantees that at least one
    parameter lies outside its train range (re-drawing one from the outside part if needed).
    """
    _check_family(family)
    if distribution not in CUP_DISTRIBUTIONS:
        raise ValueError(f"unknown distribution {distribution!r}; valid distributions: "
                         f"{', '.join(CUP_DISTRIBUTIONS)}")
    ranges = CUP_PARAM_RANGES[family][distribution]
    train = CUP_PARAM_RANGES[family]["train"]
    for _ in range(1000):
        values = {name: float(rng.uniform(lo, hi)) for name, (lo, hi) in ranges.items()}
        if distribution == "ood" and not any(_outside(values[n], train[n]) for n in values):
            name = list(ranges)[int(rng.integers(len(ranges)))]
            values[name] = _sample_outside(rng, ranges[name], train[name])
        params = CupParams(
            family=family,
            height=values["height"],
            top_radius=values["top_radius"],
            bottom_radius=values["top_radius"] - values["taper"],
            wall_thickness=values["wall_thickness"],
            base_thickness=values["base_thickness"],
            belly=values.get("belly", 0.0),
            handle="handle_size" in values,
            handle_size=values.get("handle_size", 0.0),
        )
        try:
            params.validate()
        except ValueError:
            continue  # e.g. wide rim + negative taper exceeds the gripper limit: redraw
        return params
    raise RuntimeError(f"could not sample a valid {family} cup from {distribution} ranges")


def _outside(value: float, rng_train: Range) -> bool:
    return value < rng_train[0] or value > rng_train[1]


def _sample_outside(rng: np.random.Generator, wide: Range, narrow: Range) -> float:
    """Uniform sample from wide minus narrow (both ood ranges strictly contain train ranges)."""
    below = max(0.0, narrow[0] - wide[0])
    above = max(0.0, wide[1] - narrow[1])
    u = float(rng.uniform(0.0, below + above))
    return wide[0] + u if u < below else narrow[1] + (u - below)


# --------------------------------------------------------------------------------------------
# Asset
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CupAsset:
    """A built cup: mesh files (cup frame) plus the cavity profile used by the fluid code."""

    params: CupParams
    visual_mesh_path: Path  # closed revolved surface (+ handle), with vertex normals
    collision_part_paths: tuple[Path, ...]  # one convex .obj per part (wall_*, base, handle_*)
    cavity_radii: np.ndarray  # inner profile radii (m), from inner floor to rim
    cavity_heights: np.ndarray  # heights (m) above the inner floor, 0 ... rim, increasing
    cavity_floor_z: float  # z of the inner floor in the cup frame (= base_thickness)
    cavity_volume: float  # m^3, exact volume of the revolved cavity
    wall_volume: float  # m^3 of material (body + handle)
    collision_max_intrusion: float = 0.0  # worst protrusion of collision hulls into the cavity, m

    @property
    def rim_height(self) -> float:
        """Cavity depth: rim height above the inner floor, m."""
        return float(self.cavity_heights[-1])

    def inner_radius(self, fill_height: np.ndarray | float) -> np.ndarray:
        """Cavity radius at heights measured from the inner floor (exact profile), m."""
        return inner_radius_at(self.params, np.asarray(fill_height) + self.cavity_floor_z)

    def empty_mass(self, density: float = 1200.0) -> float:
        """Mass of the empty cup in kg (default density: polycarbonate-like plastic)."""
        return density * self.wall_volume

    def liquid_volume(self, fill_height: float) -> float:
        """Volume (m^3) of liquid filled to fill_height above the inner floor."""
        if not 0.0 <= fill_height <= self.rim_height + 1e-12:
            raise ValueError(f"fill_height {fill_height} m outside valid range "
                             f"[0, {self.rim_height:.4f}] m (rim above the inner floor)")
        z0 = self.cavity_floor_z
        return _integrate_pi_r2(self.params, z0, z0 + min(fill_height, self.rim_height), True)

    def liquid_mass(self, fill_height: float, liquid_density: float = 1000.0) -> float:
        """Mass (kg) of liquid filled to fill_height (m) above the inner floor."""
        return liquid_density * self.liquid_volume(fill_height)


def _cavity_profile(p: CupParams) -> tuple[np.ndarray, np.ndarray]:
    z = _z_samples(p, p.base_thickness, p.height, _CAVITY_SAMPLES)
    return inner_radius_at(p, z), z - p.base_thickness


def _geometry(p: CupParams, files: tuple[Path, ...], visual: Path,
              intrusion: float) -> CupAsset:
    radii, heights = _cavity_profile(p)
    cavity = _integrate_pi_r2(p, p.base_thickness, p.height, inner=True)
    material = _integrate_pi_r2(p, 0.0, p.height, inner=False) - cavity
    if p.handle:
        # Tube volume (Pappus); the ends buried in the wall (~2 * pi a^2 * w / 2) are negligible.
        material += np.pi * HANDLE_TUBE_RADIUS**2 * _handle_length(p)
    return CupAsset(
        params=p,
        visual_mesh_path=visual,
        collision_part_paths=files,
        cavity_radii=radii,
        cavity_heights=heights,
        cavity_floor_z=p.base_thickness,
        cavity_volume=cavity,
        wall_volume=float(material),
        collision_max_intrusion=intrusion,
    )


def _load_cached(directory: Path) -> tuple[tuple[Path, ...], Path, float] | None:
    """Return (parts, visual, intrusion) if the cache entry is complete, else None."""
    try:
        meta = json.loads((directory / "meta.json").read_text())
    except (OSError, ValueError):
        return None
    if meta.get("version") != GEOMETRY_VERSION:
        return None
    paths = [directory / name for name in [meta["visual"], *meta["collision"]]]
    if not all(path.is_file() and path.stat().st_size > 0 for path in paths):
        return None
    return tuple(paths[1:]), paths[0], float(meta["max_intrusion"])


def _write_asset(p: CupParams, directory: Path) -> None:
    v, f = _visual_mesh(p)
    _write_obj(directory / "visual.obj", v, f, _vertex_normals(v, f))
    names = []
    counts = {"wall": 0, "base": 0, "handle": 0}
    for role, points in collision_part_points(p):
        hull = trimesh.convex.convex_hull(points)
        # PhysX re-hulls every file anyway; we verify here that each one is a proper solid so a
        # degenerate part can never silently vanish from the collision shape.
        if not (hull.is_watertight and hull.is_convex and hull.volume > 0.0):
            raise RuntimeError(f"collision part {role} #{counts[role]} of {p} is not a valid hull")
        name = f"collision_{role}_{counts[role]:02d}.obj"
        counts[role] += 1
        _write_obj(directory / name, hull.vertices, hull.faces, None)
        names.append(name)
    if len(names) > MAX_COLLISION_PARTS:
        raise RuntimeError(f"{len(names)} collision parts exceed {MAX_COLLISION_PARTS}")
    intrusion = max(band.intrusion for band in _wall_bands(p))
    meta = {"version": GEOMETRY_VERSION, "params": asdict(p), "visual": "visual.obj",
            "collision": names, "max_intrusion": intrusion}
    # meta.json last: its presence marks a complete entry.
    (directory / "meta.json").write_text(json.dumps(meta, indent=1))


def build_cup_asset(params: CupParams, cache_dir: Path | None = None) -> CupAsset:
    """Build (or load from cache) the meshes of ``params``.

    Files live in ``cache_dir/<family>-<key>/`` (default ``$FMB_ASSET_DIR/cups`` or
    ``~/.cache/fmb/cups``). A new entry is written into a temporary directory and renamed into
    place, so concurrent processes never see half-written files; an incomplete entry (files
    missing) is rebuilt.
    """
    params.validate()
    root = Path(cache_dir) if cache_dir is not None else asset_cache_dir("cups")
    final = root / f"{params.family}-{params.key()}"
    build_atomically(final, lambda tmp: _write_asset(params, tmp),
                     lambda d: _load_cached(d) is not None)
    cached = _load_cached(final)
    assert cached is not None  # build_atomically raised otherwise
    parts, visual, intrusion = cached
    return _geometry(params, parts, visual, intrusion)


def load_collision_parts(asset: CupAsset) -> list[trimesh.Trimesh]:
    """Load the convex collision parts as trimesh meshes (for tests / debugging)."""
    return [trimesh.load(path, force="mesh") for path in asset.collision_part_paths]
