"""FMB-CupTransport-v1: carry a liquid-filled cup to a raised platform without spilling."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from mani_skill.agents.robots.panda.panda_wristcam import PandaWristCam
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.registration import REGISTERED_ENVS, register
from mani_skill.utils.structs.types import GPUMemoryConfig, SimConfig

from fluid import DEFAULT_SCHEME as DEFAULT_LIQUID_SCHEME
from fmb_tasks.assets.robot import ROBOT_VISUALS
from fmb_tasks.env_ids import ENV_ID, ENV_VARIANTS, MAX_EPISODE_STEPS
from fmb_tasks.envs.episode_selection import configs_for_seeds, requested_config_indices
from fmb_tasks.envs.liquid import CupLiquid, check_liquid_kwargs
from fmb_tasks.envs.running_metrics import Acc, accumulate
from fmb_tasks.envs.scene_builder import (
    ROBOT_BASE_POSE,
    ROBOT_REST_QPOS,
    CupTransportSceneBuilder,
)
from fmb_tasks.language import tokenize
from fmb_tasks.splits import (
    EpisodeConfig,
    check_split,
    episode_config,
    instruction_one_hot,
)

SIM_FREQ = 100  # Hz, PhysX steps (the liquid steps with each)
CONTROL_FREQ = 20  # Hz, policy actions
SPILL_TOLERANCE = 0.05  # success needs less than 5% of the particles spilled (paper)
UPRIGHT_TOLERANCE_DEG = 10.0  # a placed cup must stand within 10 deg of vertical
PLACE_HEIGHT_TOLERANCE = 0.01  # m between the cup's outer bottom and the platform top
CUP_REST_SPEED = 0.05  # m/s; a cup moving faster is not "resting" on the platform


class CupTransportEnv(BaseEnv):
    """**Task Description:**
    Grasp a cup filled with liquid, carry it to a raised platform and put it down upright
    without spilling. The whole trajectory matters: tilt, jerk and sloshing are all scored.

    **Randomizations** (fixed per config index of each split, see ``fmb_tasks.splits``):
    - the cup: five procedural families (tumbler, pint glass, beer mug, stemless wine glass,
      can), each with its own radius, height, taper, wall and base thickness, handle;
    - the cup's position on the table and its yaw; the fill level;
    - the platform's position, height, size and colour; table texture, lighting, background;
    - the robot's initial joint positions (Gaussian noise, from the reset seed).

    **Success Conditions:**
    - the cup stands on the platform (its bottom within 1 cm of the top, inside the footprint,
      at rest), upright within 10 deg, released by the gripper, the robot static, and less
      than 5% of the liquid spilled.

    **Goal Specification:**
    - the platform's top-centre position (``goal_pos``) and a language instruction naming the
      cup and the platform's colour (``info["instruction"]``, token ids in the obs extras).

    **Task kwargs** (besides ManiSkill's own):
    - ``split``: one of ``fmb_tasks.splits.SPLITS``;
    - ``fluid`` (True): simulate the liquid (Taichi SPH) at every physics step;
    - ``particle_spacing`` (0.005 m): liquid resolution, about 1-2.4k particles per cup;
    - ``fluid_two_way`` (True): also apply the sloshing force to the cup (CPU backend);
    - ``liquid_in_sensors`` (False): draw the liquid into the RGB observations;
    - ``liquid_scheme`` (``fluid.DEFAULT_SCHEME``, "wcsph"): the liquid solver, one of
      ``fluid.SCHEMES`` ("wcsph": weakly compressible SPH, on linear sloshing theory's first
      mode, damping and tilt; "pbf": position-based fluids, stiffer and far more damped;
      ``docs/liquid.md``);
    - ``fluid_sleep_after`` (1.0 s, None: never): hold the liquid at rest once the cup has
      stood still this long (the liquid config's ``sleep_after``); any cup motion wakes it;
    - ``robot_init_qpos_noise`` (0.02 rad);
    - ``robot_visuals`` ("light"): the Panda's visual meshes, one of
      ``fmb_tasks.assets.robot.ROBOT_VISUALS``. "light" replaces the wrist camera's 425k-triangle
      mesh by its housing box and decimates the arm's meshes (3 mm cells); physics, kinematics
      and states are the same, and sensor pictures render several times faster on CPU Vulkan.
      "original" is mani-skill's own panda_wristcam.
    """

    ROBOT_UIDS = ("panda_wristcam",)
    # What ManiSkill sees as robot_uids is the agent class of the chosen robot_visuals.
    SUPPORTED_ROBOTS = [*ROBOT_UIDS, *ROBOT_VISUALS.values()]
    SUPPORTED_REWARD_MODES = ("dense", "normalized_dense", "sparse", "none")
    agent: PandaWristCam

    def __init__(
        self,
        *args: Any,
        split: str = "train",
        robot_uids: str = "panda_wristcam",
        robot_init_qpos_noise: float = 0.02,
        robot_visuals: str = "light",
        fluid: bool = True,
        particle_spacing: float = 0.005,
        fluid_two_way: bool = True,
        liquid_in_sensors: bool = False,
        fluid_sleep_after: float | None = 1.0,
        liquid_scheme: str = DEFAULT_LIQUID_SCHEME,
        num_envs: int = 1,
        reconfiguration_freq: int | None = None,
        **kwargs: Any,
    ) -> None:
        check_split(split)
        if robot_uids not in self.ROBOT_UIDS:
            raise ValueError(f"unsupported robot {robot_uids!r}; valid: {list(self.ROBOT_UIDS)}")
        if robot_visuals not in ROBOT_VISUALS:
            raise ValueError(f"unknown robot_visuals {robot_visuals!r}; valid: "
                             f"{list(ROBOT_VISUALS)}")
        self.robot_visuals = robot_visuals
        check_liquid_kwargs(liquid_scheme, particle_spacing)
        self.liquid_scheme = liquid_scheme
        self.split = split
        self.fluid_enabled = bool(fluid)
        self.particle_spacing = float(particle_spacing)
        # The liquid's mass is always carried by the cup body; with two-way coupling the
        # low-pass-filtered sloshing force and torque (see CupLiquid.sloshing_wrench) are
        # applied as well.
        self.fluid_two_way = bool(fluid_two_way)
        # Draw the particles into the RGB observations too (videos always show them).
        self.liquid_in_sensors = bool(liquid_in_sensors)
        self.fluid_sleep_after = fluid_sleep_after
        self.liquid: CupLiquid | None = None
        self.robot_init_qpos_noise = robot_init_qpos_noise
        self.episode_configs: list[EpisodeConfig] = []
        self._pending_configs: dict[int, EpisodeConfig] = {}
        if reconfiguration_freq is None:
            # Every episode may bring a different cup, so a single env rebuilds its scene at
            # every reset; parallel envs rebuild only when the requested configs need it.
            reconfiguration_freq = 1 if num_envs == 1 else 0
        # The agent class itself (ManiSkill accepts one): same uid, so states keep their keys.
        super().__init__(*args, robot_uids=ROBOT_VISUALS[robot_visuals], num_envs=num_envs,
                         reconfiguration_freq=reconfiguration_freq, **kwargs)

    def task_kwargs(self) -> dict[str, Any]:
        """Every task kwarg that changes an episode, with the value this env runs with; a
        trajectory file that records them rebuilds the same env whatever the defaults are."""
        return dict(split=self.split, robot_init_qpos_noise=self.robot_init_qpos_noise,
                    robot_visuals=self.robot_visuals, fluid=self.fluid_enabled,
                    particle_spacing=self.particle_spacing, fluid_two_way=self.fluid_two_way,
                    liquid_in_sensors=self.liquid_in_sensors,
                    fluid_sleep_after=self.fluid_sleep_after, liquid_scheme=self.liquid_scheme)

    # ------------------------------------------------------------------ configuration --
    @property
    def _default_sim_config(self) -> SimConfig:
        return SimConfig(sim_freq=SIM_FREQ, control_freq=CONTROL_FREQ,
                         gpu_memory_config=GPUMemoryConfig(max_rigid_contact_count=2**21,
                                                           max_rigid_patch_count=2**19))

    @property
    def _default_sensor_configs(self) -> list[CameraConfig]:
        pose = sapien_utils.look_at(eye=[0.45, 0.0, 0.45], target=[-0.12, 0.0, 0.05])
        return [CameraConfig("front_camera", pose, 128, 128, np.deg2rad(75), 0.01, 10)]

    @property
    def _default_human_render_camera_configs(self) -> CameraConfig:
        # High enough to look into an upright cup: the liquid shows in the videos.
        pose = sapien_utils.look_at([0.45, 0.55, 0.85], [-0.15, 0.0, 0.08])
        return CameraConfig("render_camera", pose, 512, 512, 1.0, 0.01, 10)

    # ---------------------------------------------------------------------- episodes --
    def reset(self, seed: int | list[int] | None = None, options: dict | None = None):
        """ManiSkill's reset, plus ``options["config_index"]`` to pick a split's config.

        Without ``config_index`` an episode uses config ``episode_seed % num_configs(split)``.
        A reset whose configs need a different cup or platform than the loaded ones triggers a
        scene rebuild, so the scene always matches the episode's config.
        """
        options = dict(options) if options else {}
        env_idx = options.get("env_idx")
        targets = (list(range(self.num_envs)) if env_idx is None
                   else [int(i) for i in np.asarray(torch.as_tensor(env_idx).cpu())])
        indices = requested_config_indices(self.split, seed, options, len(targets))
        self._pending_configs = {}
        if indices is not None:
            new = {e: episode_config(self.split, int(i)) for e, i in zip(targets, indices)}
            needs_rebuild = len(self.episode_configs) != self.num_envs or any(
                cfg.geometry_key() != self.episode_configs[e].geometry_key()
                for e, cfg in new.items())
            if needs_rebuild:
                if env_idx is not None and len(targets) != self.num_envs:
                    raise ValueError("a partial reset (options['env_idx']) cannot change the cup "
                                     "or platform geometry; reset all envs or keep the configs")
                options["reconfigure"] = True
            self._pending_configs = new
        return super().reset(seed=seed, options=options)

    # ------------------------------------------------------------------ scene loading --
    def _load_agent(self, options: dict) -> None:
        super()._load_agent(options, ROBOT_BASE_POSE)

    def _load_scene(self, options: dict) -> None:
        configs = configs_for_seeds(self.split, self._episode_seed)
        for env, config in self._pending_configs.items():
            configs[env] = config
        self.episode_configs = configs
        self.scene_builder = CupTransportSceneBuilder(self.scene)
        self.scene_builder.build(configs)
        self.cup = self.scene_builder.cup
        self.platform = self.scene_builder.platform
        self.table = self.scene_builder.table

    def _load_lighting(self, options: dict) -> None:
        self.scene_builder.load_lighting(self.episode_configs, self.enable_shadow)

    def _after_reconfigure(self, options: dict) -> None:
        assets = self.scene_builder.cup_assets
        with torch.device(self.device):
            self.cup_bottom_radius = torch.tensor([c.cup.bottom_radius for c in
                                                   self.episode_configs], dtype=torch.float32)
            self.cup_height = torch.tensor([c.cup.height for c in self.episode_configs],
                                           dtype=torch.float32)
            self.cavity_depth = torch.tensor([float(a.cavity_heights[-1]) for a in assets],
                                             dtype=torch.float32)
            self.platform_half_size = torch.tensor(
                [c.platform_half_size for c in self.episode_configs], dtype=torch.float32)
            self.platform_height = torch.tensor(
                [c.platform_height for c in self.episode_configs], dtype=torch.float32)
            self.spill_fraction = torch.zeros(self.num_envs)
            self._accumulators = torch.zeros((self.num_envs, Acc.SIZE))
        if self.fluid_enabled:
            if self.liquid is None:
                device = "cuda" if self.gpu_sim_enabled else "cpu"
                self.liquid = CupLiquid(self.num_envs, self.particle_spacing, device,
                                        sleep_after=self.fluid_sleep_after,
                                        scheme=self.liquid_scheme)
            self.liquid.load_scene(self.episode_configs, self.scene_builder)
        # A reset to saved env states skips _initialize_episode; keep the per-episode tensors
        # consistent with the scene that was just built in that case too.
        self._refresh_episode_tensors()

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict) -> None:
        for env, config in self._pending_configs.items():
            self.episode_configs[env] = config
        self._pending_configs = {}
        self._refresh_episode_tensors()
        idx = env_idx.cpu().tolist()
        with torch.device(self.device):
            self.scene_builder.initialize([self.episode_configs[i] for i in idx])
            noise = self._batched_episode_rng[idx].normal(
                0, self.robot_init_qpos_noise, len(ROBOT_REST_QPOS))
            qpos = np.asarray(noise).reshape(len(idx), -1) + ROBOT_REST_QPOS
            qpos[:, -2:] = 0.04  # gripper fully open
            self.agent.reset(torch.as_tensor(qpos, dtype=torch.float32, device=self.device))
            self.agent.robot.set_pose(ROBOT_BASE_POSE)
            self._accumulators[env_idx] = 0.0
            self.spill_fraction[env_idx] = 0.0
        if self.liquid is not None:
            self.liquid.reset_episodes([self.episode_configs[i] for i in idx], idx,
                                       [self.scene_builder.fill_heights[i] for i in idx])

    def _refresh_episode_tensors(self) -> None:
        """Per-episode task values that may change without a scene rebuild: the goal position
        (platform centre and height), the fill fraction and the instruction tokens."""
        with torch.device(self.device):
            self.goal_pos = torch.tensor(
                [[*c.platform_center_xy, c.platform_height] for c in self.episode_configs],
                dtype=torch.float32)
            self.fill_fraction = torch.tensor([c.fill_fraction for c in self.episode_configs],
                                              dtype=torch.float32)
            self.instruction_tokens = torch.as_tensor(
                np.stack([tokenize(c.instruction) for c in self.episode_configs]))
            self.instruction_one_hot = torch.as_tensor(
                np.stack([instruction_one_hot(c) for c in self.episode_configs]))

    # ------------------------------------------------------------------ per-step hooks --
    @property
    def control_dt(self) -> float:
        return 1.0 / self.control_freq

    def cup_tilt(self) -> torch.Tensor:
        """Angle (rad) between the cup's axis and world vertical, per env."""
        q = self.cup.pose.q
        cos_tilt = 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2)
        return torch.arccos(torch.clamp(cos_tilt, -1.0, 1.0))

    def _before_simulation_step(self) -> None:
        super()._before_simulation_step()
        if self.liquid is None or not self.fluid_two_way or self.gpu_sim_enabled:
            # GPU: applying per-step forces needs PhysX's GPU force buffers; not done yet.
            return
        self.liquid.apply_sloshing_wrench(self.cup, 1.0 / self.sim_freq)

    def _after_simulation_step(self) -> None:
        super()._after_simulation_step()
        if self.liquid is None:
            return
        if self.gpu_sim_enabled:
            self.scene._gpu_fetch_all()
        self.spill_fraction = self.liquid.step_with_cup(self.cup, 1.0 / self.sim_freq,
                                                        self.device)

    def _after_control_step(self) -> None:
        super()._after_control_step()
        if self.gpu_sim_enabled:
            # Poses are read below; make sure the GPU buffers are current.
            self.scene._gpu_fetch_all()
        self._accumulate_metrics(self.cup_tilt(), self.agent.tcp.pose.p)

    def _accumulate_metrics(self, tilt: torch.Tensor, tcp: torch.Tensor) -> None:
        accumulate(self._accumulators, tilt, tcp, self.control_dt)
        acc = self._accumulators
        if hasattr(self, "cup"):
            # The contact query is the costliest part of a state step; evaluate() of the same
            # step reuses it.
            self._step_grasped = self.agent.is_grasping(self.cup)
            acc[:, Acc.EVER_GRASPED] = torch.maximum(acc[:, Acc.EVER_GRASPED],
                                                     self._step_grasped.float())

    # ---------------------------------------------------------------------- evaluation --
    def evaluate(self) -> dict[str, Any]:
        cup_pose = self.cup.pose
        tilt = self.cup_tilt()
        is_grasped = getattr(self, "_step_grasped", None)
        self._step_grasped = None
        if is_grasped is None:
            is_grasped = self.agent.is_grasping(self.cup)
        offset = cup_pose.p[:, :2] - self.goal_pos[:, :2]
        inside = torch.all(offset.abs() <= (self.platform_half_size - 0.5 *
                                            self.cup_bottom_radius)[:, None], dim=-1)
        on_top = (cup_pose.p[:, 2] - self.platform_height).abs() <= PLACE_HEIGHT_TOLERANCE
        resting = torch.linalg.norm(self.cup.linear_velocity, dim=-1) <= CUP_REST_SPEED
        is_placed = inside & on_top & resting
        is_upright = torch.rad2deg(tilt) <= UPRIGHT_TOLERANCE_DEG
        is_released = ~is_grasped
        is_robot_static = self.agent.is_static(0.2)
        low_spill = self.spill_fraction < SPILL_TOLERANCE
        acc = self._accumulators
        return dict(
            is_grasped=is_grasped,
            ever_grasped=acc[:, Acc.EVER_GRASPED] > 0,
            is_placed=is_placed,
            is_upright=is_upright,
            is_released=is_released,
            is_robot_static=is_robot_static,
            spill_fraction=self.spill_fraction.clone(),
            tilt_deg=torch.rad2deg(tilt),
            tilt_rad=tilt,
            tcp_pos=self.agent.tcp.pose.p.clone(),
            orientation_error=acc[:, Acc.OE].clone(),
            max_tilt_deg=torch.rad2deg(acc[:, Acc.MAX_TILT]),
            trajectory_smoothness=acc[:, Acc.JERK_SQ_SUM] / torch.clamp(acc[:, Acc.JERK_COUNT],
                                                                         min=1.0),
            success=is_placed & is_upright & is_released & is_robot_static & low_spill,
            instruction=[c.instruction for c in self.episode_configs],
        )

    def _get_obs_extra(self, info: dict) -> dict[str, torch.Tensor]:
        # What the instruction asks for, as a network can use it: the cup family and the
        # platform colour one-hot. The flat ``state`` vector carries only that (raw token ids
        # are integers no baseline normalises); dict observations keep the token ids too.
        obs = dict(
            tcp_pose=self.agent.tcp.pose.raw_pose,
            goal_pos=self.goal_pos,
            instruction_one_hot=self.instruction_one_hot,
            is_grasped=info["is_grasped"],
        )
        if self.obs_mode != "state":
            obs["instruction_tokens"] = self.instruction_tokens
        if "state" in self.obs_mode:
            cup_p = self.cup.pose.p
            obs.update(
                cup_pose=self.cup.pose.raw_pose,
                cup_size=torch.stack([self.cup_bottom_radius, self.cup_height,
                                      self.cavity_depth], dim=-1),
                platform_size=torch.stack([self.platform_half_size, self.platform_height], -1),
                tcp_to_cup_pos=cup_p - self.agent.tcp.pose.p,
                cup_to_goal_pos=self.goal_pos - cup_p,
                fill_fraction=self.fill_fraction,
                spill_fraction=self.spill_fraction,
            )
        return obs

    def grasp_point(self) -> torch.Tensor:
        """World position of the cup's axis at 55% of its height, where a side grasp goes."""
        axis = self.cup.pose.to_transformation_matrix()[:, :3, 2]
        return self.cup.pose.p + axis * (0.55 * self.cup_height)[:, None]

    def compute_dense_reward(self, obs: Any, action: torch.Tensor, info: dict) -> torch.Tensor:
        tcp_to_cup = torch.linalg.norm(self.grasp_point() - self.agent.tcp.pose.p, dim=-1)
        reward = 1 - torch.tanh(5 * tcp_to_cup)
        grasped = info["is_grasped"].float()
        reward = reward + grasped
        cup_to_goal = torch.linalg.norm(self.goal_pos - self.cup.pose.p, dim=-1)
        reward = reward + grasped * (1 - torch.tanh(5 * cup_to_goal))
        placed = info["is_placed"].float()
        reward = reward + placed * info["is_upright"].float()
        qvel = torch.linalg.norm(self.agent.robot.get_qvel()[..., :-2], dim=-1)
        reward = reward + placed * info["is_released"].float() * (2 - torch.tanh(5 * qvel))
        # Tilt and spill cost throughout, not only at the end: the task is about the path.
        reward = reward - info["tilt_rad"] / (np.pi / 2) - 2 * info["spill_fraction"]
        return torch.where(info["success"], torch.full_like(reward, 6.0), reward)

    def compute_normalized_dense_reward(self, obs: Any, action: torch.Tensor,
                                        info: dict) -> torch.Tensor:
        return self.compute_dense_reward(obs=obs, action=action, info=info) / 6.0

    # ------------------------------------------------------------------------ render --
    def render_rgb_array(self, camera_name: str | None = None):
        images = super().render_rgb_array(camera_name)
        if self.liquid is None or images is None or len(self._human_render_cameras) != 1:
            return images
        return self.liquid.draw_on_camera(images, next(iter(self._human_render_cameras.values())))

    def _get_obs_sensor_data(self, apply_texture_transforms: bool = True) -> dict:
        data = super()._get_obs_sensor_data(apply_texture_transforms)
        if self.liquid is not None and self.liquid_in_sensors and apply_texture_transforms:
            self.liquid.draw_on_sensors(data, self._sensors)
        return data

    # ------------------------------------------------------------------- state dicts --
    def get_state_dict(self, include_fluid: bool = True) -> dict:
        """ManiSkill's state plus ``task`` (running metrics) and ``fluid`` (the liquid, left
        out with ``include_fluid=False``: recorders that store it only every few steps)."""
        state = super().get_state_dict()
        # Every entry is (num_envs, D): ManiSkill's replay tool indexes states as 2-D arrays.
        state["task"] = {"accumulators": self._accumulators.clone(),
                         "spill_fraction": self.spill_fraction[:, None].clone()}
        if self.liquid is not None and include_fluid:
            state["fluid"] = self.liquid.state_per_env(self.device)
        return state

    def set_state_dict(self, state: dict, env_idx: torch.Tensor | None = None) -> None:
        super().set_state_dict(state, env_idx)
        self._step_grasped = None
        task = state.get("task")
        if task is None:
            # Older trajectory files hold only PhysX state; keep the running accumulators.
            return
        if self.liquid is not None and "fluid" in state:
            self.liquid.load_state_per_env(state["fluid"], env_idx)
        idx = slice(None) if env_idx is None else env_idx
        for key, target in (("accumulators", self._accumulators),
                            ("spill_fraction", self.spill_fraction)):
            if key in task:
                value = torch.as_tensor(task[key], dtype=torch.float32, device=self.device)
                target[idx] = value.reshape(target[idx].shape)


# ManiSkill's own registry (its tools look envs up there); gymnasium's registration is done
# by fmb_tasks.registration, without importing this module.
for _env_id, _defaults in ENV_VARIANTS.items():
    if _env_id not in REGISTERED_ENVS:
        register(_env_id, CupTransportEnv, max_episode_steps=MAX_EPISODE_STEPS,
                 default_kwargs=dict(_defaults))

__all__ = ["CupTransportEnv", "ENV_ID"]
