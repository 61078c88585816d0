"""A render-light copy of ManiSkill's Panda with the wrist camera (``panda_wristcam``).

Without a GPU, SAPIEN renders with Mesa's CPU Vulkan driver, where the cost of a picture
grows with the triangles in view, not with the pixels. The wrist camera's visual mesh
(``realsense2_description/meshes/d415.stl``) alone has 425k triangles, three times the whole
arm, and the arm's links another 150k. At the 128x128 sensor resolution one pixel covers
about 5 mm at the front camera's working distance, so none of that detail can show.

``light_panda_urdf()`` writes a copy of mani-skill's ``panda_v3.urdf`` into the asset cache
that differs only in its visual geometry:

* the D415's visual becomes a box of the size of its collision box (99 x 23 x 20 mm, the
  camera's real housing), in the same aluminium material;
* each arm link's ``.glb`` visual is decimated by vertex clustering on a ``cell`` grid
  (default 3 mm), keeping every part and its PBR colour (parts under 500 triangles, small
  coloured details, are kept as they are).

Links, joints, inertias, collision meshes and the SRDF are the original ones (the collision
and realsense folders are symlinked), so physics, kinematics, motion planning and recorded
states are unchanged; the articulation keeps the name ``panda_wristcam``.
"""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

import numpy as np
import trimesh
from mani_skill import PACKAGE_ASSET_DIR
from mani_skill.agents.robots.panda.panda_wristcam import PandaWristCam

from fmb_tasks.assets.cache import asset_cache_dir, build_atomically

VISUAL_VERSION = 2
SOURCE_DIR = Path(PACKAGE_ASSET_DIR) / "robots" / "panda"
SOURCE_URDF = SOURCE_DIR / "panda_v3.urdf"
DEFAULT_CELL = 0.003  # m: below the ~5 mm a 128x128 sensor pixel covers at 0.5 m
# Links 0-6 are seen only from the front camera, 0.4 m away or more, where a 128x128 pixel
# covers 5 mm or more; the wrist camera sees the hand, the fingers and at most link 7.
FAR_LINKS = ("link0.glb", "link1.glb", "link2.glb", "link3.glb", "link4.glb", "link5.glb",
             "link6.glb")
DEFAULT_FAR_CELL = 0.006  # m: the surface moves < 5.2 mm, about one such pixel
MIN_FACES_TO_DECIMATE = 500
_CAMERA_MESH = "realsense2_description/meshes/d415.stl"


def cluster_decimate(vertices: np.ndarray, faces: np.ndarray,
                     cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertex-clustering decimation: merge the vertices in each ``cell``-sized grid cube into
    their mean, drop the triangles that collapse and the duplicates left behind.

    Every output vertex lies within half a cell diagonal of the input vertices it replaces,
    so the surface moves by less than ``cell * sqrt(3) / 2``; face winding is kept.
    """
    if cell <= 0:
        raise ValueError(f"cell must be a positive length in m, got {cell}")
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    keys = np.floor(vertices / cell).astype(np.int64)
    _, cluster, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    cluster = cluster.reshape(-1)
    merged = np.zeros((len(counts), 3))
    np.add.at(merged, cluster, vertices)
    merged /= counts[:, None]
    tri = cluster[faces]
    tri = tri[(tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])]
    # The same three clusters may survive from several input triangles: keep the first.
    _, first = np.unique(np.sort(tri, axis=1), axis=0, return_index=True)
    tri = tri[np.sort(first)]
    used, tri = np.unique(tri, return_inverse=True)
    return merged[used], tri.reshape(-1, 3)


def _decimate_glb(source: Path, target: Path, cell: float) -> None:
    scene = trimesh.load(source, force="scene")
    for name, mesh in list(scene.geometry.items()):
        if len(mesh.faces) < MIN_FACES_TO_DECIMATE:
            continue  # small coloured details (link6's lights) would vanish in a cell
        vertices, faces = cluster_decimate(mesh.vertices, mesh.faces, cell)
        material = getattr(mesh.visual, "material", None)
        light = trimesh.Trimesh(vertices, faces, process=False)
        if material is not None:
            light.visual = trimesh.visual.TextureVisuals(material=material)
        scene.geometry[name] = light
    scene.export(target)


def _write_light_copy(directory: Path, cell: float, far_cell: float) -> None:
    urdf = SOURCE_URDF.read_text()
    visual_dir = directory / "visual_light"
    visual_dir.mkdir()
    for glb in sorted(set(re.findall(r'filename="(franka_description/meshes/visual/[^"]+)"',
                                     urdf))):
        name = Path(glb).name
        _decimate_glb(SOURCE_DIR / glb, visual_dir / name, far_cell if name in FAR_LINKS else cell)
        urdf = urdf.replace(f'filename="{glb}"', f'filename="visual_light/{name}"')
    # The D415: its visual becomes its own collision box, placed like the collision box.
    link = re.search(r'<link name="camera_link">.*?</link>', urdf, re.S)
    if link is None or _CAMERA_MESH not in link.group(0):
        raise RuntimeError(f"{SOURCE_URDF} has no camera_link with {_CAMERA_MESH}")
    block = link.group(0)
    collision = re.search(r'<collision>\s*<origin ([^/]*)/>\s*<geometry>\s*<box size="([^"]+)"',
                          block)
    if collision is None:
        raise RuntimeError("camera_link has no box collision to copy")
    origin, size = collision.groups()
    visual = re.search(r"<visual>.*?</visual>", block, re.S).group(0)
    material = re.search(r'<material name="[^"]*"/>', visual)
    new_visual = (f"<visual>\n      <origin {origin}/>\n      <geometry>\n        "
                  f"<box size=\"{size}\"/>\n      </geometry>\n      "
                  f"{material.group(0) if material else ''}\n    </visual>")
    urdf = urdf.replace(block, block.replace(visual, new_visual))
    (directory / SOURCE_URDF.name).write_text(urdf)
    shutil.copy(SOURCE_URDF.with_suffix(".srdf"), directory / SOURCE_URDF.with_suffix(".srdf").name)
    # Collision meshes (and anything else the files name) resolve through the originals.
    for folder in ("franka_description", "realsense2_description"):
        os.symlink(SOURCE_DIR / folder, directory / folder)
    (directory / "complete").write_text(f"{VISUAL_VERSION}\n")


def light_panda_urdf(cache_dir: Path | None = None, cell: float = DEFAULT_CELL,
                     far_cell: float = DEFAULT_FAR_CELL) -> Path:
    """Path of the render-light ``panda_v3.urdf`` copy (built on first use, ~2 s).

    Written into a temporary folder and renamed into place, so concurrent processes (the
    evaluation's workers) never load half-written files.
    """
    if cell <= 0 or far_cell <= 0:
        raise ValueError(f"cell and far_cell must be positive lengths in m, got {cell}, "
                         f"{far_cell}")
    root = Path(cache_dir) if cache_dir is not None else asset_cache_dir("robots")
    final = root / f"panda_v3_light-v{VISUAL_VERSION}-{cell * 1000:.2f}-{far_cell * 1000:.2f}mm"
    build_atomically(final, lambda tmp: _write_light_copy(tmp, cell, far_cell),
                     lambda d: (d / "complete").is_file())
    return final / SOURCE_URDF.name


class LightPandaWristCam(PandaWristCam):
    """ManiSkill's ``panda_wristcam`` (same uid, controllers, sensors and physics) loaded from
    the render-light URDF copy above. Not registered: the task passes the class itself."""

    @property
    def urdf_path(self) -> str:  # type: ignore[override]
        return str(light_panda_urdf())


# The task's ``robot_visuals`` choices: agent class per name.
ROBOT_VISUALS: dict[str, type[PandaWristCam]] = {
    "light": LightPandaWristCam,
    "original": PandaWristCam,
}
