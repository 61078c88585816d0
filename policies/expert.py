"""The demo planner as a closed-loop-at-reset expert: ``scripts/eval.py --policy expert``.

At each reset it reads the scene as the data pipeline does (segmented cup point cloud from the
rendered cameras, scene geometry from the simulator: privileged), proposes and judges grasps,
plans the best ones with mplib + TOPP-RA and then executes the cheapest plan's joint targets.
It runs without the screens: an evaluation scores what happens, it does not pick executions.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from policies.base import Policy

_PLANNERS: dict[int, Any] = {}


class ExpertPolicy(Policy):
    control_mode = "pd_joint_pos"
    name = "expert"

    def __init__(self, grasps_to_plan: int = 4) -> None:
        self.grasps_to_plan = grasps_to_plan
        self.failure: str | None = None

    def reset(self, env: Any) -> None:
        start = env.unwrapped.agent.robot.get_qpos()[0].cpu().numpy().astype(np.float64)
        plan, self.failure = plan_transport(env, self.grasps_to_plan)
        if plan is not None:
            self._actions = plan.actions()
        else:
            # No plan: hold still with the gripper open (the trial then fails honestly).
            self._actions = np.concatenate([start[:7], [1.0]])[None].astype(np.float32)

    def act(self, obs: Any, step: int) -> torch.Tensor:
        action = self._actions[min(step, len(self._actions) - 1)]
        return torch.as_tensor(action, dtype=torch.float32)[None]


def plan_transport(env: Any, grasps_to_plan: int = 4) -> tuple[Any | None, str | None]:
    """The data pipeline's plan for the env's current episode (no screens): the cheapest of up
    to ``grasps_to_plan`` judged grasps, or ``(None, reason)`` when none could be planned.
    Deterministic for a given episode seed."""
    from fmb_tasks.datagen.grasps import (
        estimate_normals,
        sample_antipodal_grasps,
        select_diverse,
        voxel_downsample,
    )
    from fmb_tasks.datagen.judges import GeometricJudge
    from fmb_tasks.datagen.planner import PlanningError, TransportPlanner
    from fmb_tasks.datagen.scene import capture_object_cloud, scene_geometry

    base = env.unwrapped
    if base.num_envs != 1:
        raise ValueError("the expert plans for one env at a time (CPU simulator)")
    key = id(base)
    if key not in _PLANNERS:
        _PLANNERS.clear()
        _PLANNERS[key] = TransportPlanner(env)
    planner = _PLANNERS[key]
    rng = np.random.default_rng(int(base._episode_seed[0]))
    geometry = scene_geometry(env)
    cloud = capture_object_cloud(env, base.cup)
    points, views = voxel_downsample(cloud.points, 0.003, cloud.viewpoints)
    candidates = select_diverse(sample_antipodal_grasps(
        points, estimate_normals(points, views), rng), rng)
    judge = GeometricJudge()
    judged = sorted(((judge.judge(c, geometry, cloud), c) for c in candidates),
                    key=lambda vc: -vc[0].confidence)
    start = base.agent.robot.get_qpos()[0].cpu().numpy().astype(np.float64)
    plans, failure = [], None
    for verdict, candidate in judged:
        if not verdict.accept or len(plans) >= grasps_to_plan:
            continue
        try:
            plans.append(planner.plan(candidate, geometry, start, rng))
        except PlanningError as error:
            failure = str(error)
    if not plans:
        return None, failure or "no judged grasp"
    return min(plans, key=lambda p: p.cost), None
