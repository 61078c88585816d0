"""Procedural, revolved cup assets: parameters, sampling, meshes and exact convex collision.

Everything here depends only on numpy and trimesh (no ManiSkill / SAPIEN import), so assets can be
generated, cached and inspected standalone, e.g. in a preprocessing job.

Cup frame: origin at the centre of the outer bottom, z up, the axis of revolution is z.
All lengths are metres, masses kilograms, volumes cubic metres.

This module is the public cup API and builds the assets (``CupAsset``, ``build_cup_asset``);
the rest lives by job beside it: ``cup_params`` (families, ranges, ``CupParams``, sampling),
``cup_profile`` (the revolved profile, volumes), ``cup_collision`` (the convex parts) and
``cup_mesh`` (the visual mesh, OBJ files).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import trimesh

from fmb_tasks.assets.cache import asset_cache_dir, build_atomically
from fmb_tasks.assets.cup_collision import (
    COLLISION_SECTORS,
    MAX_COLLISION_PARTS,
    _wall_bands,
    collision_part_points,
)
from fmb_tasks.assets.cup_mesh import _vertex_normals, _visual_mesh, _write_obj
from fmb_tasks.assets.cup_params import (
    CUP_DISTRIBUTIONS,
    CUP_FAMILIES,
    CUP_PARAM_RANGES,
    GEOMETRY_VERSION,
    MAX_OUTER_RADIUS,
    CupParams,
    sample_cup_params,
)
from fmb_tasks.assets.cup_profile import (
    HANDLE_TUBE_RADIUS,
    _handle_length,
    _integrate_pi_r2,
    _z_samples,
    inner_radius_at,
    max_outer_radius,
    outer_radius_at,
)

__all__ = [
    "COLLISION_SECTORS",
    "CUP_DISTRIBUTIONS",
    "CUP_FAMILIES",
    "CUP_PARAM_RANGES",
    "GEOMETRY_VERSION",
    "MAX_COLLISION_PARTS",
    "MAX_OUTER_RADIUS",
    "CupAsset",
    "CupParams",
    "build_cup_asset",
    "collision_part_points",
    "inner_radius_at",
    "load_collision_parts",
    "max_outer_radius",
    "outer_radius_at",
    "sample_cup_params",
]

# Cavity profile resolution handed to the fluid code.
_CAVITY_SAMPLES = 33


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
