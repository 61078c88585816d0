"""Builds the cup-transport scene: textured table, background, raised platform, cup, lights.

Every per-episode object is built once per sub-scene (``set_scene_idxs``) and merged into one
batched ``Actor``, as ManiSkill's own multi-object tasks do, so the same code serves the CPU
backend (one sub-scene) and GPU-parallel sub-scenes that each hold a different cup.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sapien
import sapien.render
import torch
from mani_skill.envs.scene import ManiSkillScene
from mani_skill.utils.structs.actor import Actor
from mani_skill.utils.structs.pose import Pose
from transforms3d.euler import euler2quat

from fmb_tasks.assets.cups import CupAsset, build_cup_asset
from fmb_tasks.assets.textures import texture_path, tiled_plane_path
from fmb_tasks.splits import PLATFORM_COLOURS, EpisodeConfig

TABLE_CENTER_X = -0.12
TABLE_HALF_SIZE = (0.62, 0.9, 0.46)  # m; the top face is at z = 0
ROBOT_BASE_POSE = sapien.Pose([-0.615, 0.0, 0.0])
# Panda "ready" posture used by ManiSkill's table tasks for panda_wristcam.
ROBOT_REST_QPOS = np.array(
    [0.0, np.pi / 8, 0.0, -np.pi * 5 / 8, 0.0, np.pi * 3 / 4, -np.pi / 4, 0.04, 0.04]
)
CUP_WALL_DENSITY = 1200.0  # kg/m^3, a polycarbonate-like cup; glass would be about 2500
LIQUID_DENSITY = 1000.0  # kg/m^3, water

_CUP_COLOURS: dict[str, tuple[float, float, float, float]] = {
    "tumbler": (0.70, 0.82, 0.90, 1.0),
    "pint_glass": (0.82, 0.88, 0.86, 1.0),
    "beer_mug": (0.92, 0.80, 0.45, 1.0),
    "stemless_wine": (0.78, 0.72, 0.88, 1.0),
    "can": (0.75, 0.12, 0.12, 1.0),
}


@dataclass(frozen=True)
class LightingPreset:
    ambient: tuple[float, float, float]
    directional: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...]


LIGHTINGS: dict[str, LightingPreset] = {
    "daylight": LightingPreset((0.3, 0.3, 0.3), (((1, 1, -1), (1.0, 1.0, 1.0)),
                                                 ((0, 0, -1), (0.8, 0.8, 0.8)))),
    "warm_lamp": LightingPreset((0.3, 0.25, 0.2), (((-1, 0.5, -1), (1.0, 0.85, 0.6)),
                                                   ((0, 0, -1), (0.6, 0.5, 0.4)))),
    "dim_blue": LightingPreset((0.10, 0.12, 0.20), (((0.5, -1, -1), (0.45, 0.5, 0.8)),)),
    "low_side": LightingPreset((0.15, 0.15, 0.15), (((1, 0.2, -0.3), (1.4, 1.3, 1.2)),)),
}


def _textured_material(texture: str) -> sapien.render.RenderMaterial:
    material = sapien.render.RenderMaterial(base_color=[1.0, 1.0, 1.0, 1.0], roughness=0.7)
    material.base_color_texture = sapien.render.RenderTexture2D(str(texture_path(texture)))
    return material


def _component(actor_obj: sapien.Entity) -> sapien.physx.PhysxRigidBaseComponent:
    return actor_obj.find_component_by_type(sapien.physx.PhysxRigidBaseComponent)


def _set_cup_inertial(actor_obj: sapien.Entity, asset: CupAsset, fill_height: float) -> float:
    """Make the cup body carry its liquid: total mass, centre of mass and inertia.

    PhysX computed the wall's inertial from the convex parts at ``CUP_WALL_DENSITY``. The liquid
    is added as a solid cylinder of the same volume (radius from the mean cavity cross-section)
    sitting on the inner floor, combined with the parallel-axis theorem. Returns the total mass.
    """
    body = actor_obj.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
    wall_mass = float(body.mass)
    wall_com = np.asarray(body.cmass_local_pose.p, dtype=np.float64)
    wall_inertia = np.asarray(body.inertia, dtype=np.float64)  # principal, in cmass frame
    liquid_mass = asset.liquid_mass(fill_height, LIQUID_DENSITY) if fill_height > 0 else 0.0
    if liquid_mass <= 0:
        return wall_mass
    radius = np.sqrt(liquid_mass / LIQUID_DENSITY / (np.pi * fill_height))
    liquid_com = np.array([0.0, 0.0, asset.cavity_floor_z + fill_height / 2])
    i_axial = 0.5 * liquid_mass * radius**2
    i_lateral = liquid_mass * (3 * radius**2 + fill_height**2) / 12
    total = wall_mass + liquid_mass
    com = (wall_mass * wall_com + liquid_mass * liquid_com) / total
    # Revolved bodies: principal axes stay the body axes, so combine diagonal terms only.
    def shifted(inertia: np.ndarray, mass: float, offset: np.ndarray) -> np.ndarray:
        d = offset
        return inertia + mass * np.array([d[1] ** 2 + d[2] ** 2, d[0] ** 2 + d[2] ** 2,
                                          d[0] ** 2 + d[1] ** 2])

    inertia = shifted(wall_inertia, wall_mass, wall_com - com) + shifted(
        np.array([i_lateral, i_lateral, i_axial]), liquid_mass, liquid_com - com)
    body.set_mass(total)
    body.set_cmass_local_pose(sapien.Pose(com.tolist()))
    body.set_inertia(inertia.tolist())
    return total


class CupTransportSceneBuilder:
    """Loads and places everything but the robot for a batch of ``EpisodeConfig``s."""

    def __init__(self, scene: ManiSkillScene) -> None:
        self.scene = scene
        self.cup_assets: list[CupAsset] = []
        self.cup_masses: list[float] = []
        self.liquid_masses: list[float] = []
        self.fill_heights: list[float] = []  # m above each cup's inner floor

    # --------------------------------------------------------------- loading (reconfigure) --
    def build(self, configs: list[EpisodeConfig]) -> None:
        if len(configs) != self.scene.num_envs:
            raise ValueError(f"need one config per sub-scene ({self.scene.num_envs}), "
                             f"got {len(configs)}")
        self.table = self._merge([self._build_table(i, c) for i, c in enumerate(configs)], "table")
        self.background = self._merge(
            [self._build_background(i, c) for i, c in enumerate(configs)], "background")
        self.platform = self._merge(
            [self._build_platform(i, c) for i, c in enumerate(configs)], "platform")
        self.cup_assets = [build_cup_asset(c.cup) for c in configs]
        self.cup = self._merge(
            [self._build_cup(i, c, a) for i, (c, a) in enumerate(zip(configs, self.cup_assets))],
            "cup")

    def _merge(self, actors: list[Actor], name: str) -> Actor:
        # Per-sub-scene actors are replaced by one merged, batched actor in the state registry,
        # exactly like ManiSkill's PickSingleYCB does.
        for actor in actors:
            self.scene.remove_from_state_dict_registry(actor)
        merged = Actor.merge(actors, name=name)
        self.scene.add_to_state_dict_registry(merged)
        return merged

    def _build_table(self, idx: int, config: EpisodeConfig) -> Actor:
        builder = self.scene.create_actor_builder()
        half = TABLE_HALF_SIZE
        local = sapien.Pose([0.0, 0.0, -half[2]])
        builder.add_box_collision(pose=local, half_size=half)
        builder.add_box_visual(pose=local, half_size=half,
                               material=_textured_material(config.scene.table_texture))
        # The top face again as a quad with the texture tiled at its real scale, a hair above
        # the box so it wins the depth test.
        builder.add_visual_from_file(
            str(tiled_plane_path(config.scene.table_texture, half[0], half[1])),
            pose=sapien.Pose([0.0, 0.0, 5e-4]))
        builder.initial_pose = sapien.Pose([TABLE_CENTER_X, 0.0, 0.0])
        builder.set_scene_idxs([idx])
        return builder.build_kinematic(name=f"table-{idx}")

    def _build_background(self, idx: int, config: EpisodeConfig) -> Actor:
        """Floor under the table and a backdrop behind the robot, seen by the front camera."""
        builder = self.scene.create_actor_builder()
        material = _textured_material(config.scene.background)
        floor_z = -2 * TABLE_HALF_SIZE[2]
        builder.add_box_collision(pose=sapien.Pose([0, 0, floor_z - 0.05]), half_size=(4, 4, 0.05))
        builder.add_box_visual(pose=sapien.Pose([0, 0, floor_z - 0.05]), half_size=(4, 4, 0.05),
                               material=material)
        builder.add_box_visual(pose=sapien.Pose([-1.6, 0, floor_z + 1.5]),
                               half_size=(0.05, 4, 1.5), material=material)
        builder.initial_pose = sapien.Pose()
        builder.set_scene_idxs([idx])
        return builder.build_kinematic(name=f"background-{idx}")

    def _build_platform(self, idx: int, config: EpisodeConfig) -> Actor:
        builder = self.scene.create_actor_builder()
        half = (config.platform_half_size, config.platform_half_size, config.platform_height / 2)
        rgb = PLATFORM_COLOURS[config.platform_colour]
        builder.add_box_collision(half_size=half)
        builder.add_box_visual(half_size=half, material=sapien.render.RenderMaterial(
            base_color=[*rgb, 1.0], roughness=0.5))
        builder.initial_pose = sapien.Pose([*config.platform_center_xy, half[2]])
        builder.set_scene_idxs([idx])
        return builder.build_kinematic(name=f"platform-{idx}")

    def _build_cup(self, idx: int, config: EpisodeConfig, asset: CupAsset) -> Actor:
        builder = self.scene.create_actor_builder()
        material = sapien.physx.PhysxMaterial(static_friction=1.0, dynamic_friction=0.9,
                                              restitution=0.0)
        for part in asset.collision_part_paths:
            builder.add_convex_collision_from_file(str(part), material=material,
                                                   density=CUP_WALL_DENSITY)
        builder.add_visual_from_file(
            str(asset.visual_mesh_path),
            material=sapien.render.RenderMaterial(base_color=list(_CUP_COLOURS[config.cup.family]),
                                                  roughness=0.3, metallic=0.1))
        builder.initial_pose = sapien.Pose([*config.cup_xy, 0.0])
        builder.set_scene_idxs([idx])
        cup = builder.build(name=f"cup-{idx}")
        shapes = _component(cup._objs[0]).get_collision_shapes()
        if len(shapes) != len(asset.collision_part_paths):
            # SAPIEN drops shapes that fail to cook without a word; a cup missing wall segments
            # would leak the liquid, so refuse to go on.
            raise RuntimeError(f"cup {config.cup_instance}: {len(shapes)} collision shapes cooked, "
                               f"expected {len(asset.collision_part_paths)}")
        fill = config.fill_fraction * float(asset.cavity_heights[-1])
        self.cup_masses.append(_set_cup_inertial(cup._objs[0], asset, fill))
        self.liquid_masses.append(asset.liquid_mass(fill, LIQUID_DENSITY))
        self.fill_heights.append(fill)
        return cup

    def load_lighting(self, configs: list[EpisodeConfig], shadow: bool) -> None:
        # ManiSkill has one ambient colour for all sub-scenes; directional lights are per scene.
        self.scene.set_ambient_light(list(LIGHTINGS[configs[0].scene.lighting].ambient))
        for idx, config in enumerate(configs):
            preset = LIGHTINGS[config.scene.lighting]
            for k, (direction, colour) in enumerate(preset.directional):
                self.scene.add_directional_light(list(direction), list(colour),
                                                 shadow=shadow and k == 0, shadow_scale=5,
                                                 shadow_map_size=1024, scene_idxs=[idx])

    # ---------------------------------------------------------- placement (episode reset) --
    def initialize(self, configs: list[EpisodeConfig]) -> None:
        """Place cup and platform for the envs being reset (one config each, in order)."""
        device = self.scene.device
        cup_p = torch.tensor([[*c.cup_xy, 0.0] for c in configs], dtype=torch.float32)
        cup_q = torch.tensor(np.array([euler2quat(0, 0, c.cup_yaw) for c in configs]),
                             dtype=torch.float32)
        self.cup.set_pose(Pose.create_from_pq(p=cup_p.to(device), q=cup_q.to(device)))
        self.cup.set_linear_velocity(torch.zeros((len(configs), 3), device=device))
        self.cup.set_angular_velocity(torch.zeros((len(configs), 3), device=device))
        platform_p = torch.tensor(
            [[*c.platform_center_xy, c.platform_height / 2] for c in configs], dtype=torch.float32)
        self.platform.set_pose(Pose.create_from_pq(p=platform_p.to(device)))
