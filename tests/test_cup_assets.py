"""Procedural cup assets: sampling ranges, convex collision exactness, volumes, caching, errors.

Pure numpy/trimesh (no SAPIEN); the whole file runs in a few seconds.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import trimesh

from fmb_tasks.assets.cups import (
    CUP_FAMILIES,
    CUP_PARAM_RANGES,
    MAX_COLLISION_PARTS,
    MAX_OUTER_RADIUS,
    CupAsset,
    CupParams,
    build_cup_asset,
    inner_radius_at,
    outer_radius_at,
    sample_cup_params,
)

EXPECTED_PARTS = {"tumbler": 21, "pint_glass": 21, "beer_mug": 27, "stemless_wine": 61, "can": 41}
SEEDS = (0, 1, 2)
# numpy 2 renamed trapz; the project pins numpy < 2 but keep the test future-proof.
_trapz = getattr(np, "trapezoid", None) or np.trapz


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("cups")


@pytest.fixture(scope="module")
def assets(cache: Path) -> dict[tuple[str, str, int], CupAsset]:
    built = {}
    for family in CUP_FAMILIES:
        for dist in ("train", "ood"):
            for seed in SEEDS:
                params = sample_cup_params(family, np.random.default_rng(seed), dist)
                built[family, dist, seed] = build_cup_asset(params, cache)
    return built


def _halfspaces(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    normals = mesh.face_normals
    return normals, np.einsum("ij,ij->i", normals, mesh.triangles[:, 0])


def _inside(mesh: trimesh.Trimesh, points: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    # Exact containment for a convex hull (trimesh.contains needs rtree, absent here).
    normals, offsets = _halfspaces(mesh)
    return np.all(points @ normals.T <= offsets + tol, axis=1)


def _parts(asset: CupAsset) -> list[tuple[str, trimesh.Trimesh]]:
    out = []
    for path in asset.collision_part_paths:
        role = path.stem.split("_")[1]
        out.append((role, trimesh.load(path, force="mesh")))
    return out


def _cyl(r: np.ndarray, theta: np.ndarray, z: np.ndarray) -> np.ndarray:
    return np.stack([r * np.cos(theta), r * np.sin(theta), z], axis=1)


def test_sampling_is_valid_and_graspable(assets: dict[tuple[str, str, int], CupAsset]) -> None:
    for (family, _dist, _seed), asset in assets.items():
        p = asset.params
        p.validate()
        assert p.family == family
        z = np.linspace(0.0, p.height, 2001)
        assert float(np.max(outer_radius_at(p, z))) <= MAX_OUTER_RADIUS + 1e-12
        assert float(np.min(inner_radius_at(p, z))) > 0.01
        assert p.handle == (family == "beer_mug")
        assert isinstance(p.display_name(), str) and p.display_name()
        assert asset.visual_mesh_path.is_file()


def test_ood_leaves_train_ranges() -> None:
    for family in CUP_FAMILIES:
        train = CUP_PARAM_RANGES[family]["train"]
        rng = np.random.default_rng(7)
        for _ in range(20):
            p = sample_cup_params(family, rng, "ood")
            values = {"height": p.height, "top_radius": p.top_radius,
                      "taper": p.top_radius - p.bottom_radius, "wall_thickness": p.wall_thickness,
                      "base_thickness": p.base_thickness, "belly": p.belly,
                      "handle_size": p.handle_size}
            outside = [n for n, (lo, hi) in train.items()
                       if not lo - 1e-12 <= values[n] <= hi + 1e-12]
            assert outside, f"ood {family} sample inside every train range: {p}"
        for _ in range(20):
            p = sample_cup_params(family, rng, "train")
            assert train["height"][0] <= p.height <= train["height"][1]
            assert train["wall_thickness"][0] <= p.wall_thickness <= train["wall_thickness"][1]


def test_display_names() -> None:
    names = {f: sample_cup_params(f, np.random.default_rng(0)).display_name()
             for f in CUP_FAMILIES}
    assert names == {"tumbler": "tumbler", "pint_glass": "pint glass", "beer_mug": "beer mug",
                     "stemless_wine": "stemless wine glass", "can": "can"}


def test_collision_parts_are_convex_and_counted(
        assets: dict[tuple[str, str, int], CupAsset]) -> None:
    for (family, _dist, seed), asset in assets.items():
        if seed != 0:
            continue
        parts = _parts(asset)
        assert len(parts) == EXPECTED_PARTS[family] <= MAX_COLLISION_PARTS
        assert sum(role == "base" for role, _ in parts) == 1
        assert sum(role == "handle" for role, _ in parts) == (6 if family == "beer_mug" else 0)
        for _role, mesh in parts:
            assert mesh.is_watertight and mesh.is_convex and mesh.volume > 0.0
        assert asset.collision_max_intrusion < 1e-3


@pytest.mark.parametrize("family", CUP_FAMILIES)
@pytest.mark.parametrize("dist", ["train", "ood"])
def test_parts_keep_cavity_free_and_cover_wall(
        assets: dict[tuple[str, str, int], CupAsset], family: str, dist: str) -> None:
    asset = assets[family, dist, 0]
    p = asset.params
    parts = _parts(asset)
    rng = np.random.default_rng(1)
    n = 4000

    # Strictly inside the cavity (1 mm margin to the wall): no part may contain these.
    z = rng.uniform(p.base_thickness + 1e-3, p.height, n)
    r = (inner_radius_at(p, z) - 1e-3) * np.sqrt(rng.uniform(0.0, 1.0, n))
    cavity = _cyl(r, rng.uniform(0.0, 2 * np.pi, n), z)
    for role, mesh in parts:
        assert not np.any(_inside(mesh, cavity)), f"{role} part intrudes into the cavity"

    def covered(points: np.ndarray) -> np.ndarray:
        hit = np.zeros(len(points), dtype=bool)
        for _role, mesh in parts:
            hit |= _inside(mesh, points)
        return hit

    # Mid-wall and mid-base points: all must be inside some part (the wall is sealed).
    z = rng.uniform(p.base_thickness + 1e-4, p.height - 1e-4, n)
    r = 0.5 * (inner_radius_at(p, z) + outer_radius_at(p, z))
    assert np.all(covered(_cyl(r, rng.uniform(0.0, 2 * np.pi, n), z)))
    z = rng.uniform(0.1, 0.9, n) * p.base_thickness
    r = (outer_radius_at(p, z) - 1e-3) * np.sqrt(rng.uniform(0.0, 1.0, n))
    assert np.all(covered(_cyl(r, rng.uniform(0.0, 2 * np.pi, n), z)))
    # Outer skin: 0.2 mm inside the true outer surface is still solid (grasp sees the real radius).
    z = rng.uniform(1e-4, p.height - 1e-4, n)
    r = outer_radius_at(p, z) - 2e-4
    assert np.all(covered(_cyl(r, rng.uniform(0.0, 2 * np.pi, n), z)))


def test_visual_mesh_is_closed_revolved_surface(
        assets: dict[tuple[str, str, int], CupAsset]) -> None:
    for family in CUP_FAMILIES:
        asset = assets[family, "train", 0]
        p = asset.params
        text = asset.visual_mesh_path.read_text()
        assert "\nvn " in text
        mesh = trimesh.load(asset.visual_mesh_path, force="mesh", process=True)
        # Merging the duplicated seam vertices closes the surface.
        mesh.merge_vertices(merge_tex=True, merge_norm=True)
        body = mesh.split(only_watertight=False)
        assert len(body) == (2 if p.handle else 1)
        lo, hi = mesh.bounds
        assert lo[2] == pytest.approx(0.0, abs=1e-9) and hi[2] == pytest.approx(p.height)
        if not p.handle:
            assert mesh.is_watertight
            assert mesh.volume == pytest.approx(asset.wall_volume, rel=0.03)
            radial = np.linalg.norm(mesh.vertices[:, :2], axis=1)
            assert radial.max() <= MAX_OUTER_RADIUS + 1e-9
        else:
            assert hi[0] == pytest.approx(
                float(outer_radius_at(p, p.height * 0.5)) + p.handle_size, abs=2e-3)


def _straight(**kw: float) -> CupParams:
    base = dict(family="tumbler", height=0.1, top_radius=0.03, bottom_radius=0.03,
                wall_thickness=0.002, base_thickness=0.006)
    base.update(kw)
    return CupParams(**base)


def test_volumes_and_liquid_mass(cache: Path) -> None:
    p = _straight()
    asset = build_cup_asset(p, cache)
    r, h = 0.028, 0.094
    assert asset.cavity_floor_z == pytest.approx(0.006)
    assert asset.cavity_heights[0] == 0.0 and asset.cavity_heights[-1] == pytest.approx(h)
    assert np.all(np.diff(asset.cavity_heights) > 0)
    assert np.allclose(asset.cavity_radii, r)
    assert asset.cavity_volume == pytest.approx(math.pi * r**2 * h, rel=5e-3)
    assert asset.liquid_mass(h / 2) == pytest.approx(1000.0 * math.pi * r**2 * h / 2, rel=1e-9)
    assert asset.liquid_mass(h, 800.0) == pytest.approx(800.0 * asset.cavity_volume)
    outer = math.pi * 0.03**2 * 0.1
    assert asset.wall_volume == pytest.approx(outer - math.pi * r**2 * h, rel=1e-9)
    assert asset.empty_mass(1000.0) == pytest.approx(1000.0 * asset.wall_volume)
    with pytest.raises(ValueError, match="fill_height"):
        asset.liquid_mass(h + 1e-3)
    with pytest.raises(ValueError):
        asset.liquid_mass(-1e-3)

    # Curved profiles: compare with a dense trapezoid integral of pi r(z)^2.
    for family in ("stemless_wine", "can", "pint_glass"):
        q = sample_cup_params(family, np.random.default_rng(3), "ood")
        a = build_cup_asset(q, cache)
        z = np.linspace(q.base_thickness, q.height, 20001)
        ref = _trapz(math.pi * inner_radius_at(q, z) ** 2, z)
        assert a.cavity_volume == pytest.approx(ref, rel=1e-6)
        # cavity arrays describe the same profile
        assert np.allclose(a.cavity_radii, inner_radius_at(q, a.cavity_heights + q.base_thickness))
        half = 0.5 * a.rim_height
        zh = np.linspace(q.base_thickness, q.base_thickness + half, 20001)
        ref_half = _trapz(math.pi * inner_radius_at(q, zh) ** 2, zh)
        assert a.liquid_mass(half, 1000.0) == pytest.approx(1000.0 * ref_half, rel=1e-6)


def test_cache_reuses_and_repairs(tmp_path: Path) -> None:
    p = _straight(height=0.09)
    first = build_cup_asset(p, tmp_path)
    files = [first.visual_mesh_path, *first.collision_part_paths]
    mtimes = [f.stat().st_mtime_ns for f in files]
    second = build_cup_asset(p, tmp_path)
    assert second.visual_mesh_path == first.visual_mesh_path
    assert second.collision_part_paths == first.collision_part_paths
    assert [f.stat().st_mtime_ns for f in files] == mtimes
    # No temporary directories are left behind.
    assert [d.name for d in tmp_path.iterdir()] == [first.visual_mesh_path.parent.name]
    # A missing file triggers a rebuild into the same place.
    first.collision_part_paths[3].unlink()
    third = build_cup_asset(p, tmp_path)
    assert third.collision_part_paths == first.collision_part_paths
    assert all(f.is_file() for f in third.collision_part_paths)
    # Keys: stable, and different for different parameters.
    assert p.key() == _straight(height=0.09).key()
    assert p.key() != _straight(height=0.0901).key()
    assert p.key() != dataclasses.replace(p, family="pint_glass").key()


def test_default_cache_dir_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("FMB_ASSET_DIR", str(tmp_path))
    asset = build_cup_asset(_straight())
    assert asset.visual_mesh_path.is_relative_to(tmp_path / "cups")


def test_bad_inputs_name_valid_choices() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError) as err:
        sample_cup_params("goblet", rng)
    assert all(f in str(err.value) for f in CUP_FAMILIES)
    with pytest.raises(ValueError) as err:
        _straight(family="goblet").validate()
    assert all(f in str(err.value) for f in CUP_FAMILIES)
    with pytest.raises(ValueError, match="train.*ood"):
        sample_cup_params("tumbler", rng, "test")
    with pytest.raises(ValueError, match="0.038"):
        _straight(top_radius=0.045).validate()
    with pytest.raises(ValueError, match="0.038"):
        CupParams("stemless_wine", 0.1, 0.034, 0.034, 0.002, 0.005, belly=0.008).validate()
    with pytest.raises(ValueError, match=r"\[0.001, 0.01\]"):
        _straight(wall_thickness=0.02).validate()
    with pytest.raises(ValueError, match=r"\[0.05, 0.2\]"):
        _straight(height=0.3).validate()
    with pytest.raises(ValueError, match="wall_thickness"):
        _straight(top_radius=0.011, wall_thickness=0.002).validate()
    with pytest.raises(ValueError, match="beer_mug"):
        _straight(handle=True, handle_size=0.03).validate()
    with pytest.raises(ValueError, match="stemless_wine"):
        _straight(belly=0.005).validate()
    with pytest.raises(ValueError, match="handle_size"):
        _straight(family="beer_mug", handle=True, handle_size=0.2).validate()
    with pytest.raises(ValueError):
        _straight(height=float("nan")).validate()
    with pytest.raises(ValueError):
        build_cup_asset(_straight(top_radius=0.05))


def test_cache_entries_are_built_atomically_and_broken_ones_replaced(tmp_path: Path) -> None:
    from fmb_tasks.assets.cache import build_atomically

    def complete(d: Path) -> bool:
        return (d / "done").is_file()

    def write(d: Path) -> None:
        (d / "data").write_text("new")
        (d / "done").write_text("")

    final = tmp_path / "entry"
    final.mkdir()
    (final / "data").write_text("half-written")  # no marker: broken
    build_atomically(final, write, complete)
    assert (final / "data").read_text() == "new"
    build_atomically(final, lambda d: pytest.fail("rebuilt a complete entry"), complete)

    def crash(d: Path) -> None:
        raise OSError("disk full")

    with pytest.raises(OSError):
        build_atomically(tmp_path / "other", crash, complete)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["entry"]  # no temporary left
