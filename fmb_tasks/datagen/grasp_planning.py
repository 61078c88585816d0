"""Propose, judge and plan: from the scene of the env's current episode to feasible transport
plans, cheapest first. The one grasp-to-plan path of the demo pipeline and the planner expert.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fmb_tasks.datagen.grasps import (
    GraspCandidate,
    SamplerSettings,
    estimate_normals,
    sample_antipodal_grasps,
    select_diverse,
    voxel_downsample,
)
from fmb_tasks.datagen.planner import Plan, PlanningError, TransportPlanner
from fmb_tasks.datagen.scene import ObjectCloud, SceneGeometry, capture_object_cloud
from fmb_tasks.datagen.stage_clock import StageClock


@dataclass
class GraspPlans:
    """What each stage produced; ``ended_at`` names the stage that left nothing (or None)."""

    cloud: ObjectCloud | None = None
    candidates: list[GraspCandidate] = field(default_factory=list)
    plans: list[tuple[Plan, Any]] = field(default_factory=list)  # (plan, verdict), cheapest first
    rejections: list[dict[str, str]] = field(default_factory=list)  # stage and reason
    counts: Counter = field(default_factory=Counter)
    ended_at: str | None = None
    reason: str = ""


def plan_grasps(env: Any, geometry: SceneGeometry, planner: TransportPlanner, judge: Any,
                rng: np.random.Generator, grasps_to_plan: int,
                clock: StageClock | None = None) -> GraspPlans:
    """Fuse the cup's cloud, sample diverse antipodal grasps, judge them, and plan the judged
    ones in order of confidence until ``grasps_to_plan`` plans are found."""
    clock = clock or StageClock()
    out = GraspPlans()
    base = env.unwrapped
    with clock("cloud_capture"):
        out.cloud = capture_object_cloud(env, base.cup)
    with clock("proposals"):
        points, views = voxel_downsample(out.cloud.points, 0.003, out.cloud.viewpoints)
        normals = estimate_normals(points, views)
        out.candidates = select_diverse(
            sample_antipodal_grasps(points, normals, rng, SamplerSettings()), rng)
    out.counts["proposals"] = len(out.candidates)
    if not out.candidates:
        out.ended_at, out.reason = "proposal", "no antipodal grasp found"
        return out
    with clock("judging"):
        verdicts = [(judge.judge(c, geometry, out.cloud), c) for c in out.candidates]
    out.rejections += [dict(stage="judge", reason=v.reason) for v, _ in verdicts if not v.accept]
    judged = sorted([(v, c) for v, c in verdicts if v.accept], key=lambda vc: -vc[0].confidence)
    out.counts["judge_accepted"] = len(judged)
    if not judged:
        out.ended_at, out.reason = "judge", "the judge rejected every grasp"
        return out
    start = base.agent.robot.get_qpos()[0].cpu().numpy().astype(np.float64)
    for verdict, candidate in judged:
        if len(out.plans) >= grasps_to_plan:
            break
        out.counts["plans_tried"] += 1
        try:
            with clock("planning"):
                out.plans.append((planner.plan(candidate, geometry, start, rng), verdict))
        except PlanningError as error:
            out.rejections.append(dict(stage="planning", reason=str(error)))
    out.counts["plans_found"] = len(out.plans)
    if not out.plans:
        out.ended_at, out.reason = "planning", "no feasible plan for any judged grasp"
        return out
    out.plans.sort(key=lambda pv: pv[0].cost)
    return out
