"""Axisymmetric cup cavity geometry (pure numpy).

The cavity is described by its inner profile: ``radii[i]`` is the inner radius (m) at height
``heights[i]`` (m), with heights strictly increasing from 0 (the inner floor) to the rim.
Everything lives in the *cavity frame*: z up the cup axis, origin at the centre of the inner
floor.  The signed distances below are exact distances to the revolved polyline (computed in the
(r, z) half-plane), not voxel approximations, and are mirrored by the Taichi solver.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["CupCavity"]


def _segment_distance(
    q: NDArray[np.float64], a: NDArray[np.float64], b: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Euclidean distance from points ``q`` (M, 2) to segment ``a``-``b`` in the (r, z) plane."""
    ab = b - a
    t = np.clip(((q - a) @ ab) / float(ab @ ab), 0.0, 1.0)
    c = a + t[:, None] * ab
    return np.linalg.norm(q - c, axis=1)


@dataclass(frozen=True)
class CupCavity:
    """Revolved inner cavity of a cup (SI units, metres).

    Attributes:
        radii: (K,) inner radius at each profile height, > 0.
        heights: (K,) strictly increasing heights, ``heights[0] == 0`` (inner floor),
            ``heights[-1]`` is the rim height.
        wall_thickness: wall thickness (m); the outer profile is the inner profile offset
            radially by this amount (exact for vertical walls, approximate for tapered ones).
    """

    radii: NDArray[np.float64]
    heights: NDArray[np.float64]
    wall_thickness: float = 0.003
    _rz: NDArray[np.float64] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        radii = np.asarray(self.radii, dtype=np.float64).reshape(-1)
        heights = np.asarray(self.heights, dtype=np.float64).reshape(-1)
        if radii.shape != heights.shape or radii.size < 2:
            raise ValueError(
                "CupCavity: radii and heights must be 1-D arrays of equal length >= 2, got "
                f"{radii.shape} and {heights.shape}"
            )
        if not (np.all(np.isfinite(radii)) and np.all(np.isfinite(heights))):
            raise ValueError("CupCavity: radii and heights must be finite")
        if np.any(radii <= 0.0):
            raise ValueError("CupCavity: all radii must be > 0 (metres)")
        if abs(heights[0]) > 1e-12:
            raise ValueError("CupCavity: heights[0] must be 0 (the inner floor)")
        if np.any(np.diff(heights) <= 0.0):
            raise ValueError("CupCavity: heights must be strictly increasing (floor -> rim)")
        wt = float(self.wall_thickness)
        if not np.isfinite(wt) or wt <= 0.0:
            raise ValueError("CupCavity: wall_thickness must be a finite value > 0 (metres)")
        object.__setattr__(self, "radii", radii)
        object.__setattr__(self, "heights", heights)
        object.__setattr__(self, "wall_thickness", wt)
        # Open polyline: axis point on the floor, floor edge, then the wall profile up to the rim.
        rz = np.concatenate([[[0.0, 0.0]], np.stack([radii, heights], axis=1)], axis=0)
        object.__setattr__(self, "_rz", rz)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def cylinder(cls, radius: float, height: float, wall_thickness: float = 0.003) -> CupCavity:
        """Cylindrical cavity of inner ``radius`` and inner ``height`` (m)."""
        if not (np.isfinite(radius) and np.isfinite(height)) or radius <= 0 or height <= 0:
            raise ValueError("CupCavity.cylinder: radius and height must be finite and > 0 (m)")
        return cls(np.array([radius, radius]), np.array([0.0, height]), wall_thickness)

    @classmethod
    def from_profile(
        cls, radii: ArrayLike, heights: ArrayLike, wall_thickness: float = 0.003
    ) -> CupCavity:
        """Revolved inner profile: ``radii[i]`` at ``heights[i]`` (heights from 0 to the rim)."""
        return cls(np.asarray(radii, float), np.asarray(heights, float), wall_thickness)

    # ------------------------------------------------------------------ properties
    @property
    def rim_height(self) -> float:
        return float(self.heights[-1])

    @property
    def rim_radius(self) -> float:
        return float(self.radii[-1])

    @property
    def min_radius(self) -> float:
        return float(self.radii.min())

    @property
    def max_radius(self) -> float:
        return float(self.radii.max())

    def inner_polyline(self) -> NDArray[np.float64]:
        """(K+1, 2) vertices (r, z): (0, 0), (r0, 0), ..., (r_rim, H)."""
        return self._rz.copy()

    def solid_polyline(self, base_thickness: float) -> NDArray[np.float64]:
        """Open chain (r, z) around the cup wall cross-section, from the axis to the axis.

        Inner floor -> inner profile up -> rim top -> outer profile down -> outer bottom.  The
        closing edge lies on the axis r = 0 and is not a real surface, so it is omitted.  The
        traversal is clockwise, so the outward normal of edge a->b is (-(b-a).z, (b-a).r).
        """
        t = self.wall_thickness
        inner = self._rz
        outer = np.stack([self.radii + t, self.heights], axis=1)[::-1]
        bottom = np.array([[self.radii[0] + t, -base_thickness], [0.0, -base_thickness]])
        return np.concatenate([inner, outer, bottom], axis=0)

    def radius_at(self, z: ArrayLike) -> NDArray[np.float64]:
        """Inner radius at height(s) ``z`` (clamped to the profile range)."""
        return np.interp(np.asarray(z, float), self.heights, self.radii)

    def volume_below(self, z: float) -> float:
        """Cavity volume (m^3) between the floor and height ``z`` (sum of conical frusta)."""
        z = float(np.clip(z, 0.0, self.rim_height))
        hs = np.concatenate([self.heights[self.heights < z], [z]])
        rs = self.radius_at(hs)
        dz = np.diff(hs)
        r0, r1 = rs[:-1], rs[1:]
        return float(np.sum(np.pi * dz * (r0 * r0 + r0 * r1 + r1 * r1) / 3.0))

    def cross_section_area(self, z: float) -> float:
        return float(np.pi * self.radius_at(z) ** 2)

    # ------------------------------------------------------------------ distances
    def _rz_of(self, points: ArrayLike) -> NDArray[np.float64]:
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"points must have shape (M, 3), got {pts.shape}")
        return np.stack([np.hypot(pts[:, 0], pts[:, 1]), pts[:, 2]], axis=1)

    def sdf(self, points: ArrayLike, open_top: bool = False) -> NDArray[np.float64]:
        """Exact signed distance (m) to the cavity, negative inside.

        ``points`` (M, 3) in the cavity frame.  With ``open_top=False`` the cavity is closed by
        the rim disk z = H; with ``open_top=True`` only the floor and wall count as surfaces
        (what the solver uses for liquid inside the cup), and the region above the rim with
        r <= rim radius counts as inside.
        """
        q = self._rz_of(points)
        segs = [(self._rz[k], self._rz[k + 1]) for k in range(len(self._rz) - 1)]
        if not open_top:
            segs.append((self._rz[-1], np.array([0.0, self.rim_height])))
        dist = np.min(np.stack([_segment_distance(q, a, b) for a, b in segs]), axis=0)
        r, z = q[:, 0], q[:, 1]
        f = self.radius_at(np.clip(z, 0.0, self.rim_height))
        inside = (z >= 0.0) & (r <= f)
        if not open_top:
            inside &= z <= self.rim_height
        return np.where(inside, -dist, dist)

    def solid_sdf(self, points: ArrayLike, base_thickness: float) -> NDArray[np.float64]:
        """Exact signed distance (m) to the cup's solid wall + base, negative inside the solid."""
        q = self._rz_of(points)
        chain = self.solid_polyline(base_thickness)
        dist = np.min(
            np.stack([_segment_distance(q, chain[k], chain[k + 1]) for k in range(len(chain) - 1)]),
            axis=0,
        )
        # Even-odd crossing test with a ray towards +r; the axis edge (r = 0) is never crossed.
        crossings = np.zeros(len(q), dtype=np.int64)
        for k in range(len(chain) - 1):
            a, b = chain[k], chain[k + 1]
            straddle = (a[1] > q[:, 1]) != (b[1] > q[:, 1])
            with np.errstate(divide="ignore", invalid="ignore"):
                r_cross = a[0] + (q[:, 1] - a[1]) * (b[0] - a[0]) / (b[1] - a[1])
            crossings += (straddle & (q[:, 0] < r_cross)).astype(np.int64)
        inside = (crossings % 2) == 1
        return np.where(inside, -dist, dist)

    # ------------------------------------------------------------------ initial fill
    def lattice_fill(
        self, fill_height: float, spacing: float, jitter: float = 0.01, seed: int = 0
    ) -> NDArray[np.float64]:
        """Particle centres (M, 3) in the cavity frame for a liquid filled to ``fill_height``.

        The particle count is chosen so that M * spacing^3 equals the cavity volume below
        ``fill_height`` (so the settled free surface sits at ``fill_height``).  Particles are
        seeded layer by layer from the floor (layers at (k + 1/2) spacing), each layer on
        concentric rings one spacing apart, the outermost half a spacing from the wall, about
        one spacing apart along each ring: every particle then stands for a spacing^2 patch of
        the layer right up to the wall, which is what the solver's wall density term assumes.
        (A square lattice cut by a round wall leaves a ring it cannot fill: its columns stood
        10-20% too tall and collapsed after reset, and the splash of a high fill reached the
        rim.)  A tiny deterministic jitter (fraction of the spacing) breaks the symmetry.
        """
        s = float(spacing)
        target = int(round(self.volume_below(fill_height) / s**3))
        if target <= 0:
            raise ValueError(
                f"fill_height={fill_height} m holds no particle at spacing {s} m; use a larger "
                "fill height or a finer spacing"
            )
        chosen: list[NDArray[np.float64]] = []
        count = 0
        golden = np.pi * (3.0 - np.sqrt(5.0))
        zs = (np.arange(int(np.floor(self.rim_height / s))) + 0.5) * s
        zs = zs[zs <= self.rim_height - 0.5 * s]
        for k, (z, outer) in enumerate(zip(zs, self._outer_ring_radii(zs, s))):
            if np.isnan(outer):
                continue
            layer = self._ring_layer(z, outer, s, phase=k * golden)
            if len(layer) == 0:
                continue
            take = min(len(layer), target - count)
            chosen.append(layer[:take])  # centre first: a partial top layer stays centred
            count += take
            if count >= target:
                break
        if count < target:
            raise ValueError(
                f"fill_height={fill_height} m does not fit below the rim "
                f"({self.rim_height} m) at spacing {s} m; lower the fill height"
            )
        pts = np.concatenate(chosen, axis=0)
        rng = np.random.default_rng(seed)
        pts = pts + rng.uniform(-jitter * s, jitter * s, size=pts.shape)
        return pts

    def _outer_ring_radii(self, zs: NDArray[np.float64], s: float) -> NDArray[np.float64]:
        """Per layer height, the radius at which the cavity wall is half a spacing away
        (bisection, all layers at once: it runs at every reset); NaN where even the axis is
        nearer than that to a surface."""
        def depth(r: NDArray[np.float64]) -> NDArray[np.float64]:
            return -self.sdf(np.stack([r, np.zeros_like(r), zs], axis=1), open_top=True)

        lo, hi = np.zeros_like(zs), np.full_like(zs, self.max_radius)
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            deep = depth(mid) >= 0.5 * s
            lo, hi = np.where(deep, mid, lo), np.where(deep, hi, mid)
        return np.where(depth(np.zeros_like(zs)) < 0.5 * s - 1e-9, np.nan, lo)

    def _ring_layer(self, z: float, outer: float, s: float,
                    phase: float) -> NDArray[np.float64]:
        """One seeding layer at height ``z``: rings of width s from radius ``outer`` inwards,
        innermost first."""
        radii = np.arange(outer, 0.5 * s - 1e-9, -s)  # outermost first
        core = (radii[-1] if len(radii) else outer + s) - 0.5 * s  # disc left inside the rings
        rings = [(0.0 if n == 1 else 0.5 * core, n)
                 for n in [int(round(np.pi * core * core / (s * s)))] if n > 0]
        rings += [(r, max(1, int(round(2.0 * np.pi * r / s)))) for r in radii[::-1]]
        points = []
        for j, (r, n) in enumerate(rings):
            angles = phase + 0.5 * j + 2.0 * np.pi * np.arange(n) / n
            points.append(np.stack([r * np.cos(angles), r * np.sin(angles),
                                    np.full(n, z)], axis=1))
        layer = np.concatenate(points, axis=0)
        # A wall bending over the layer (a neck) may come nearer than the local radius says.
        return layer[self.sdf(layer, open_top=True) <= -0.5 * s + 1e-9]
