"""The render-light Panda: same robot for physics and states, much less geometry, same pictures."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import gymnasium as gym
import numpy as np
import pytest
import trimesh

import fmb_tasks  # noqa: F401
from fmb_tasks.assets.robot import SOURCE_URDF, cluster_decimate, light_panda_urdf


def test_cluster_decimation_keeps_the_surface_and_its_orientation():
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.05)  # 20480 faces
    cell = 0.004
    vertices, faces = cluster_decimate(sphere.vertices, sphere.faces, cell)
    light = trimesh.Trimesh(vertices, faces, process=False)
    assert len(faces) < 0.25 * len(sphere.faces)
    # Merged vertices are means of vertices on the sphere: within half a cell diagonal.
    radius = np.linalg.norm(vertices, axis=1)
    assert np.abs(radius - 0.05).max() < cell * np.sqrt(3) / 2
    # Winding kept: the enclosed volume stays positive and close to the sphere's.
    assert light.volume == pytest.approx(sphere.volume, rel=0.05)
    assert len(np.unique(np.sort(faces, axis=1), axis=0)) == len(faces)
    with pytest.raises(ValueError, match="positive"):
        cluster_decimate(sphere.vertices, sphere.faces, 0.0)


def _links(urdf: str) -> dict[str, ET.Element]:
    return {link.get("name"): link for link in ET.fromstring(urdf).iter("link")}


def test_light_urdf_changes_only_visuals(tmp_path):
    path = light_panda_urdf(tmp_path)
    assert light_panda_urdf(tmp_path) == path  # cached
    source, light = SOURCE_URDF.read_text(), path.read_text()
    src_links, light_links = _links(source), _links(light)
    assert src_links.keys() == light_links.keys()
    for name, link in src_links.items():
        for tag in ("inertial", "collision"):
            assert [ET.tostring(e) for e in link.iter(tag)] == \
                [ET.tostring(e) for e in light_links[name].iter(tag)], (name, tag)
    src_joints = [ET.tostring(j) for j in ET.fromstring(source).iter("joint")]
    assert src_joints == [ET.tostring(j) for j in ET.fromstring(light).iter("joint")]
    camera = light_links["camera_link"]
    assert camera.find("visual/geometry/box") is not None
    assert camera.find("visual/geometry/box").get("size") == \
        camera.find("collision/geometry/box").get("size")
    # Every decimated link keeps its parts and their colours, with fewer triangles.
    for mesh in light_links["panda_link6"].iter("mesh"):
        if "visual_light" in mesh.get("filename"):
            ours = trimesh.load(path.parent / mesh.get("filename"), force="scene")
    theirs = trimesh.load(SOURCE_URDF.parent / "franka_description/meshes/visual/link6.glb",
                          force="scene")
    assert set(ours.geometry) == set(theirs.geometry)
    for name, mesh in theirs.geometry.items():
        np.testing.assert_array_equal(ours.geometry[name].visual.material.baseColorFactor,
                                      mesh.visual.material.baseColorFactor)
    faces = sum(len(g.faces) for g in ours.geometry.values())
    assert faces < 0.7 * sum(len(g.faces) for g in theirs.geometry.values())
    np.testing.assert_allclose(ours.bounds, theirs.bounds, atol=0.003)


def test_light_and_original_robots_give_the_same_state_and_near_identical_pictures():
    observations, states = {}, {}
    for visuals in ("light", "original"):
        env = gym.make("FMB-CupTransport-v1", split="in_domain", obs_mode="rgbd", fluid=False,
                       robot_visuals=visuals)
        obs, _ = env.reset(seed=3)
        assert env.unwrapped.agent.robot.name == "panda_wristcam"
        observations[visuals] = {cam: obs["sensor_data"][cam]["rgb"][0].numpy().astype(float)
                                 for cam in ("front_camera", "hand_camera")}
        states[visuals] = env.unwrapped.get_state_dict()
        env.close()
    assert states["light"]["articulations"].keys() == states["original"]["articulations"].keys()
    np.testing.assert_allclose(states["light"]["articulations"]["panda_wristcam"],
                               states["original"]["articulations"]["panda_wristcam"], atol=1e-6)
    for cam, image in observations["light"].items():
        difference = np.abs(image - observations["original"][cam])
        # A lost material or a misplaced mesh changes whole regions by ~100 grey levels.
        assert difference.mean() < 3.0, cam
        assert (difference.max(axis=-1) > 30).mean() < 0.05, cam
