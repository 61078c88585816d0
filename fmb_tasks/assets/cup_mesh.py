"""The visual mesh of a cup: the revolved body with a rounded rim, the handle tube, vertex
normals, and the OBJ writer for both the visual and the collision files."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from fmb_tasks.assets.cup_profile import (
    _cyl,
    _handle_path,
    _handle_rings,
    _z_samples,
    inner_radius_at,
    outer_radius_at,
)

if TYPE_CHECKING:
    from fmb_tasks.assets.cup_params import CupParams

# Visual mesh resolution.
VISUAL_SEGMENTS = 48
_VISUAL_PROFILE_SAMPLES = 24
_VISUAL_RIM_SAMPLES = 9
_VISUAL_HANDLE_STEPS = 32
_VISUAL_HANDLE_RING = 16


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
