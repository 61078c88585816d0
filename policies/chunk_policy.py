"""LDP / DP behind the :class:`policies.base.Policy` interface.

Per control step: the observation is pushed into the image and proprio histories; the
asynchronous executor decides whether to infer a new chunk (from the newest observation) and
returns the temporally ensembled 10-D action, which is converted to a ``pd_ee_pose`` action.
The goal pose comes from a pluggable :class:`policies.goal.GoalProvider` (default: the
privileged oracle, for the standalone low-level evaluation; the hierarchical system passes the
keyframe policy's). A model trained with ``goal_source="instruction"`` (the flat LDP-only
ablation) takes no goal provider: it reads the instruction's token ids from the observation.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import torch

from policies.base import Policy
from policies.data.action_repr import GRIP, GRIPPER_OPEN_WIDTH, actions_to_pd_ee_pose, pose_to_9d
from policies.data.dataset import preprocess_images, proprio_from_obs
from policies.goal import GoalProvider, PlannerGoalProvider, make_goal_provider
from policies.nn.chunk_model import ChunkDiffusionModel
from policies.runtime.ensemble import TemporalEnsembler
from policies.runtime.executor import (
    AsyncChunkExecutor,
    ExecutionConfig,
    ObservationHistory,
    check_execution_overrides,
)
from policies.training.checkpoint import build_model, read_checkpoint


class ChunkPolicy(Policy):
    control_mode = "pd_ee_pose"
    obs_mode = "rgbd"

    def __init__(self, model: ChunkDiffusionModel, execution: ExecutionConfig,
                 goal_provider: GoalProvider | None = None, name: str | None = None,
                 seed: int = 0) -> None:
        self.model = model.eval()
        self.execution = execution
        self.goal_source = model.obs_cfg.goal_source
        if self.goal_source == "instruction":
            if goal_provider is not None:
                raise ValueError(f"{name or model.policy_type} is conditioned on the "
                                 f"instruction (goal_source='instruction') and takes no goal "
                                 f"provider; goal providers feed pose-conditioned policies")
            self.goal_provider: GoalProvider | None = None
        else:
            self.goal_provider = (goal_provider if goal_provider is not None
                                  else PlannerGoalProvider())
        self.name = name or model.policy_type
        self.seed = seed
        cfg = model.obs_cfg
        self.images = {cam: ObservationHistory(cfg.n_obs_steps) for cam in cfg.cameras}
        # Without cameras the policy reads proprioception only: no rendering needed.
        self.obs_mode = "rgbd" if cfg.cameras else "state_dict"
        self.proprio = ObservationHistory(cfg.proprio_history)
        self.ensembler = TemporalEnsembler(execution.ensemble_coefficient, execution.ensemble)
        self.executor = AsyncChunkExecutor(self._infer, self.ensembler, execution.control_dt,
                                           execution.latency_s, execution.asynchronous,
                                           execution.replan_every)

    def reset(self, env: Any) -> None:
        base = env.unwrapped
        if abs(base.control_dt - self.execution.control_dt) > 1e-9:
            self.executor.control_dt = base.control_dt
        self.root_pose = base.agent.robot.pose.raw_pose.detach().cpu().float()
        if self.goal_provider is not None:
            self.goal_provider.reset(env)
        for history in (*self.images.values(), self.proprio):
            history.reset()
        self.executor.reset()
        self.grasp_commanded = torch.zeros(base.num_envs, dtype=torch.bool)
        # Sampling noise from a per-episode generator: reruns of a trial act the same.
        self.generator = torch.Generator().manual_seed(self.seed + int(base._episode_seed[0]))

    def _observe(self, obs: dict, step: int) -> dict[str, torch.Tensor]:
        if not isinstance(obs, dict) or (self.images and "sensor_data" not in obs):
            raise ValueError(f"{self.name} needs {self.obs_mode} observations: run the env "
                             f"with obs_mode='{self.obs_mode}' (scripts/eval.py --obs-mode "
                             f"{self.obs_mode})")
        cfg = self.model.obs_cfg
        for cam, history in self.images.items():
            data = obs["sensor_data"][cam]
            depth = data["depth"].cpu() if cfg.use_depth else None
            history.push(preprocess_images(data["rgb"].cpu(), depth, cfg.input_size))
        extra = obs["extra"]
        self.proprio.push(proprio_from_obs(extra["tcp_pose"].cpu().float(),
                                           obs["agent"]["qpos"].cpu().float()))
        batch = {f"image.{cam}": h.stacked() for cam, h in self.images.items()}
        batch["proprio"] = self.proprio.stacked()
        if self.goal_provider is None:
            if "instruction_tokens" not in extra:
                raise ValueError(f"{self.name} is conditioned on the instruction: the "
                                 f"observation needs extra['instruction_tokens']")
            batch["instruction_tokens"] = extra["instruction_tokens"].cpu().long()
        else:
            goal = self.goal_provider(obs, step, self.grasp_commanded)
            batch["goal"] = pose_to_9d(goal.float())
        return batch

    def _infer(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.model.predict_chunk(batch, generator=self.generator,
                                        num_inference_steps=self.execution.num_inference_steps)

    def act_10d(self, obs: Any, step: int) -> torch.Tensor:
        action = self.executor.step(self._observe(obs, step), step)
        self.grasp_commanded |= action[:, GRIP] < 0.5 * GRIPPER_OPEN_WIDTH
        return action

    def act(self, obs: Any, step: int) -> torch.Tensor:
        return actions_to_pd_ee_pose(self.act_10d(obs, step), self.root_pose)


def load_chunk_policy(path: str | Path, goal_provider: GoalProvider | None = None,
                      goal: str | None = None, use_ema: bool = True,
                      **execution_overrides: Any) -> ChunkPolicy:
    """An LDP or DP checkpoint as a runnable policy; execution settings may be overridden
    (e.g. ``ensemble=False`` for the ablation, ``latency_s=0.1``). ``goal`` names the oracle
    goal provider of a pose-conditioned model (see ``policies.goal.GOAL_PROVIDERS``;
    default "planner") unless ``goal_provider`` is given."""
    ckpt = read_checkpoint(Path(path))
    if ckpt["policy_type"] == "vae":
        raise ValueError(f"{path} is an action autoencoder (policy_type 'vae'), not a policy; "
                         f"train an LDP on it (scripts/train_ldp.py). Runnable policy types: "
                         f"'ldp', 'dp'")
    model = build_model(ckpt, use_ema=use_ema)
    model.freeze_for_inference()
    check_execution_overrides(execution_overrides, ("goal", "goal_provider", "use_ema"))
    if model.obs_cfg.goal_source == "instruction":
        if goal is not None:
            raise ValueError(f"{path} is conditioned on the instruction "
                             f"(goal_source='instruction'); goal={goal!r} applies to "
                             f"pose-conditioned checkpoints only")
    elif goal_provider is None:
        goal_provider = make_goal_provider(goal or "planner")
    execution = replace(model.cfg.execution, **execution_overrides)
    if execution.num_inference_steps is not None:
        model.scheduler.ddim_timesteps(execution.num_inference_steps)  # validates the count
    return ChunkPolicy(model, execution, goal_provider, name=f"{ckpt['policy_type']}:{path}")
