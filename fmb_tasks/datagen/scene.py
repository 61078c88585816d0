"""What the data pipeline reads from the simulator: the segmented cup point cloud from the task's
cameras, and the scene geometry (table, platform, cup) the judge and the planner reason about.

Data generation is privileged, as in the paper (which reads the scene from Isaac Sim): the
geometry comes from the episode configuration, the point cloud from rendered RGB-D with the
simulator's segmentation instead of a learned segmenter.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import torch
from transforms3d.quaternions import quat2mat

from fmb_tasks.assets.cups import (
    CupParams,
    collision_part_points,
    inner_radius_at,
    max_outer_radius,
    outer_radius_at,
)

PROPOSAL_CAMERAS = ("front_camera", "hand_camera")


@dataclass(frozen=True)
class ObjectCloud:
    points: np.ndarray  # (N, 3) world frame
    viewpoints: np.ndarray  # (N, 3) position of the camera that saw each point
    image: np.ndarray  # (H, W, 3) uint8 RGB of the first camera, for drawing grasps on
    intrinsic: np.ndarray  # (3, 3) of the first camera
    extrinsic: np.ndarray  # (3, 4) world -> camera (OpenCV convention) of the first camera


def _to_world(position_mm: np.ndarray, seg: np.ndarray, ids: list[int],
              cam2world_gl: np.ndarray) -> np.ndarray:
    position = position_mm.reshape(-1, 3).astype(np.float64) / 1000.0
    mask = np.isin(seg.reshape(-1), ids)
    return position[mask] @ cam2world_gl[:3, :3].T + cam2world_gl[:3, 3]


def capture_object_cloud(env, actor, cameras: tuple[str, ...] = PROPOSAL_CAMERAS,
                         virtual_views: int = 4, view_distance: float = 0.45,
                         view_elevation_deg: float = 40.0, resolution: int = 128
                         ) -> ObjectCloud:
    """Fuse the pixels of ``actor`` seen by the task ``cameras`` and by ``virtual_views``
    data-generation cameras on a ring around it into one world-frame cloud (single env, CPU).

    The task cameras alone see the cup from the front and above only: at 128x128 no antipodal
    pair exists on that half shell. The paper renders its grasp-proposal point clouds in the
    simulator too; the extra views here exist only while the cloud is captured (a camera
    entity added to and removed from the render scene) and never enter observations or states.
    """
    import sapien
    from mani_skill.utils import sapien_utils

    base = env.unwrapped
    ids = [obj.per_scene_id for obj in actor._objs]
    base.scene.update_render(update_sensors=True, update_human_render_cameras=False)
    points, views, first = [], [], None
    for name in cameras:
        if name not in base.scene.sensors:
            raise ValueError(f"camera {name!r} not in the scene; cameras: "
                             f"{', '.join(base.scene.sensors)}")
        camera = base.scene.sensors[name]
        camera.capture()
        obs = camera.get_obs(rgb=True, depth=False, position=True, segmentation=True)
        params = camera.get_params()
        cam2world = params["cam2world_gl"][0].cpu().numpy().astype(np.float64)
        world = _to_world(obs["position"][0].cpu().numpy(), obs["segmentation"][0].cpu().numpy(),
                          ids, cam2world)
        points.append(world)
        views.append(np.repeat(cam2world[None, :3, 3], len(world), axis=0))
        if first is None:
            first = (obs["rgb"][0].cpu().numpy().astype(np.uint8),
                     params["intrinsic_cv"][0].cpu().numpy().astype(np.float64),
                     params["extrinsic_cv"][0].cpu().numpy().astype(np.float64))
    if virtual_views > 0:
        sub_scene = base.scene.sub_scenes[0]
        centre = actor.pose.p[0].cpu().numpy().astype(np.float64)
        entity = sapien.Entity()
        camera = sapien.render.RenderCameraComponent(resolution, resolution)
        camera.set_fovy(np.deg2rad(60.0))
        camera.near, camera.far = 0.01, 5.0
        entity.add_component(camera)
        sub_scene.add_entity(entity)
        try:
            elevation = np.deg2rad(view_elevation_deg)
            for k in range(virtual_views):
                azimuth = 2 * np.pi * (k + 0.5) / virtual_views
                eye = centre + view_distance * np.array([
                    np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                    np.sin(elevation)])
                entity.set_pose(sapien_utils.look_at(eye, centre + [0, 0, 0.05]).sp)
                sub_scene.update_render()
                camera.take_picture()
                picture = camera.get_picture("PositionSegmentation")
                world = _to_world(picture[..., :3], picture[..., 3], ids,
                                  camera.get_model_matrix().astype(np.float64))
                points.append(world)
                views.append(np.repeat(eye[None], len(world), axis=0))
        finally:
            sub_scene.remove_entity(entity)
    return ObjectCloud(np.concatenate(points), np.concatenate(views), *first)


@dataclass(frozen=True)
class SceneGeometry:
    """Table, platform and cup of one episode, world frame (m)."""

    robot_base: np.ndarray  # (3,) robot root position
    table_z: float  # table top height
    platform_center: np.ndarray  # (2,) xy
    platform_half_size: float
    platform_height: float  # top surface z
    cup_position: np.ndarray  # (3,) cup frame origin: bottom centre
    cup_rotation: np.ndarray  # (3, 3)
    cup: CupParams
    fill_height: float  # liquid height above the inner floor
    com_height: float  # height of the filled cup's centre of mass in the cup frame

    @cached_property
    def cup_parts(self) -> list[np.ndarray]:
        """Vertices of the cup's convex collision parts (wall bands, base, handle), cup frame."""
        return [points for _, points in collision_part_points(self.cup)]

    @cached_property
    def _part_hulls(self) -> list:
        from scipy.spatial import Delaunay

        return [Delaunay(points) for points in self.cup_parts]

    def inside_cup_solid(self, points: np.ndarray) -> np.ndarray:
        """Which world ``points`` lie inside the cup's material (its convex parts)."""
        local = self.to_cup_frame(points)
        inside = np.zeros(len(local), dtype=bool)
        for hull in self._part_hulls:
            inside |= hull.find_simplex(local) >= 0
        return inside

    def cup_surface_points(self) -> np.ndarray:
        """Points on the cup's collision parts, world frame (obstacles for the planner)."""
        local = np.concatenate(self.cup_parts)
        return local @ self.cup_rotation.T + self.cup_position

    @property
    def rim_height(self) -> float:
        return self.cup.height

    def to_cup_frame(self, points: np.ndarray) -> np.ndarray:
        return (np.asarray(points) - self.cup_position) @ self.cup_rotation

    def outer_radius(self, z: np.ndarray | float) -> np.ndarray:
        return outer_radius_at(self.cup, np.clip(z, 0.0, self.cup.height))

    def inner_radius(self, z: np.ndarray | float) -> np.ndarray:
        return inner_radius_at(self.cup, np.clip(z, 0.0, self.cup.height))

    @property
    def max_radius(self) -> float:
        return float(max_outer_radius(self.cup))


def _first(value) -> np.ndarray:
    if torch.is_tensor(value):
        value = value.cpu().numpy()
    return np.asarray(value, dtype=np.float64).reshape(-1, *np.shape(value)[1:])[0]


def scene_geometry(env) -> SceneGeometry:
    base = env.unwrapped
    config = base.episode_configs[0]
    cup_pose = _first(base.cup.pose.raw_pose)
    fill_height = float(base.scene_builder.fill_heights[0])
    # The filled cup's centre of mass as the simulator has it (wall + liquid, set at build).
    import sapien

    body = base.cup._objs[0].find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
    com = float(body.cmass_local_pose.p[2])
    return SceneGeometry(
        robot_base=_first(base.agent.robot.pose.p),
        table_z=0.0,
        platform_center=np.asarray(config.platform_center_xy, dtype=np.float64),
        platform_half_size=float(config.platform_half_size),
        platform_height=float(config.platform_height),
        cup_position=cup_pose[:3],
        cup_rotation=quat2mat(cup_pose[3:]),
        cup=config.cup,
        fill_height=fill_height,
        com_height=float(com),
    )
