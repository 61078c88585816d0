"""The demo planner as a closed-loop-at-reset expert: ``scripts/eval.py --policy expert``.

At each reset it reads the scene as the data pipeline does (segmented cup point cloud from the
rendered cameras, scene geometry from the simulator: privileged), proposes and judges grasps,
plans the best ones with mplib + TOPP-RA and then executes the cheapest plan's joint targets.
It runs without the screens: an evaluation scores what happens, it does not pick executions.
``carry_timing`` and ``carry_path`` pick the planner's transport as for the data pipeline
(``--policy-option carry_timing=kinematic carry_path=joint``: the planner that knows nothing
of the liquid, whose demos make the "w/o Traj. Filter" dataset).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from policies.base import Policy

_PLANNERS: dict[tuple[int, str, str], Any] = {}


class ExpertPolicy(Policy):
    control_mode = "pd_joint_pos"
    name = "expert"

    def __init__(self, grasps_to_plan: int = 4, carry_timing: str = "fluid-aware",
                 carry_path: str = "cartesian") -> None:
        from fmb_tasks.datagen.planner import check_carry

        check_carry(carry_timing, carry_path)  # before any env is made
        self.grasps_to_plan = grasps_to_plan
        self.carry = (carry_timing, carry_path)
        self.failure: str | None = None

    def reset(self, env: Any) -> None:
        start = env.unwrapped.agent.robot.get_qpos()[0].cpu().numpy().astype(np.float64)
        plan, self.failure = plan_transport(env, self.grasps_to_plan, *self.carry)
        if plan is not None:
            self._actions = plan.actions()
        else:
            # No plan: hold still with the gripper open (the trial then fails honestly).
            self._actions = np.concatenate([start[:7], [1.0]])[None].astype(np.float32)

    def act(self, obs: Any, step: int) -> torch.Tensor:
        action = self._actions[min(step, len(self._actions) - 1)]
        return torch.as_tensor(action, dtype=torch.float32)[None]


def plan_transport(env: Any, grasps_to_plan: int = 4, carry_timing: str = "fluid-aware",
                   carry_path: str = "cartesian") -> tuple[Any | None, str | None]:
    """The data pipeline's plan for the env's current episode (no screens): the cheapest of up
    to ``grasps_to_plan`` judged grasps, or ``(None, reason)`` when none could be planned.
    The transport is timed and shaped as ``planner.planner_settings(carry_timing,
    carry_path)``.  Deterministic for a given episode seed."""
    from fmb_tasks.datagen.grasp_planning import plan_grasps
    from fmb_tasks.datagen.judges import GeometricJudge
    from fmb_tasks.datagen.planner import TransportPlanner, planner_settings
    from fmb_tasks.datagen.scene import scene_geometry

    base = env.unwrapped
    if base.num_envs != 1:
        raise ValueError("the expert plans for one env at a time (CPU simulator)")
    key = (id(base), carry_timing, carry_path)
    if key not in _PLANNERS:
        _PLANNERS.clear()
        _PLANNERS[key] = TransportPlanner(env, planner_settings(carry_timing, carry_path))
    rng = np.random.default_rng(int(base._episode_seed[0]))
    found = plan_grasps(env, scene_geometry(env), _PLANNERS[key], GeometricJudge(), rng,
                        grasps_to_plan)
    if not found.plans:
        planning = [r["reason"] for r in found.rejections if r["stage"] == "planning"]
        return None, planning[-1] if planning else "no judged grasp"
    return found.plans[0][0], None
