"""Execute a plan in the simulator with the liquid, and screen it.

Two screens, as in the paper: a rule screen on the cup's tilt (more than 15 degrees at any
control step rejects, checked online so a failing execution stops early), then a physics screen
on the liquid: spill fraction and sloshing. Sloshing is measured as the rise of the liquid's
free surface at the wall over its rest level, as a fraction of the freeboard (rim height minus
rest surface height): 1 means the liquid reached the rim. The rest level is the median level
while the cup still stands untouched before the grasp: the particles are seeded on a lattice at
reset and settle during the first control steps, so the level at reset is not the rest level.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from transforms3d.quaternions import quat2mat

from fmb_tasks.datagen.planner import Plan
from fmb_tasks.datagen.recording import ExecutionRecord
from fmb_tasks.episode import first, run_episode

SETTLE_STEPS = 10  # control steps holding the last target, so the robot comes to rest


@dataclass(frozen=True)
class ScreenSettings:
    max_tilt_deg: float = 15.0  # rule screen (the paper's threshold)
    max_spill_fraction: float = 0.01  # physics screen; success itself allows 5%
    max_slosh_ratio: float = 0.6  # physics screen; surface rise / freeboard
    enabled: bool = True  # False: record everything (the "w/o Traj. Filter" dataset)


@dataclass
class Execution:
    accepted: bool
    stage: str  # "tilt_screen", "fluid_screen", "task" or "accepted"
    reason: str
    steps: int
    success: bool
    max_tilt_deg: float
    spill_fraction: float
    slosh_ratio: float
    tcp_poses: list[list[float]] = field(default_factory=list)  # per executed step, world

    def summary(self) -> dict:
        data = asdict(self)
        data.pop("tcp_poses")
        return data


def _surface_level(env) -> float | None:
    """98th percentile height of the in-cup particles in the cup frame (m), or None."""
    liquid = env.unwrapped.liquid
    if liquid is None:
        return None
    positions = liquid.positions()[0]
    in_cup = liquid.sim.particle_states()[0] == 1
    if not in_cup.any():
        return None
    pose = env.unwrapped.cup.pose.raw_pose[0].cpu().numpy().astype(np.float64)
    local = (positions[in_cup] - pose[:3]) @ quat2mat(pose[3:])
    return float(np.percentile(local[:, 2], 98))


class PlanPlayer:
    """A plan's pd_joint_pos actions as a policy for ``run_episode``."""

    def __init__(self, actions: np.ndarray) -> None:
        self.actions = torch.as_tensor(actions)

    def reset(self, env) -> None:
        pass

    def act(self, obs, step: int) -> torch.Tensor:
        return self.actions[min(step, len(self.actions) - 1)][None]


def execute_plan(env, plan: Plan, settings: ScreenSettings, rim_height: float,
                 reset_kwargs: dict, record_every_fluid: int | None = None,
                 frames: list[np.ndarray] | None = None) -> tuple[Execution,
                                                                  ExecutionRecord | None]:
    """Reset with ``reset_kwargs`` and run ``plan``'s pd_joint_pos actions; ``rim_height`` is
    the rim's height in the cup frame (m). With ``record_every_fluid`` an
    :class:`ExecutionRecord` keeps every step's state (the liquid every that many steps);
    ``frames``, when given, receives a rendered video frame per step."""
    actions = plan.actions()
    actions = np.concatenate([actions, np.repeat(actions[-1:], SETTLE_STEPS, axis=0)])
    untouched = range(min(5, plan.step_of("approach")), plan.step_of("approach"))
    levels: list[float] = []
    tcp_poses: list[list[float]] = []
    records: list[ExecutionRecord] = []

    def slosh_ratio() -> float:
        rest = [levels[k] for k in untouched if k < len(levels) and np.isfinite(levels[k])]
        later = [v for v in levels[untouched.stop:] if np.isfinite(v)]
        if not rest or not later:
            return 0.0
        rest_level = float(np.median(rest))
        return max(0.0, max(later) - rest_level) / max(rim_height - rest_level, 1e-3)

    def start(obs, info) -> None:
        if record_every_fluid is not None:
            records.append(ExecutionRecord(env, record_every_fluid))

    def screen(step, action, obs, reward, terminated, truncated, info) -> str | None:
        if records:
            records[0].add(action, reward, terminated, truncated, info)
        if frames is not None:
            frames.append(np.asarray(env.render()[0].cpu().numpy(), dtype=np.uint8))
        tcp_poses.append(env.unwrapped.agent.tcp.pose.raw_pose[0].cpu().tolist())
        level = _surface_level(env)
        levels.append(np.nan if level is None else level)
        tilt = float(first(info["tilt_deg"]))
        if settings.enabled and tilt > settings.max_tilt_deg:
            return (f"cup tilted {tilt:.1f} deg at step {step} "
                    f"(limit {settings.max_tilt_deg:.0f})")
        return None

    run = run_episode(env, PlanPlayer(actions), len(actions), reset_kwargs, on_reset=start,
                      on_step=screen)
    record = records[0] if records else None
    if run.stopped is not None:
        return Execution(False, "tilt_screen", run.stopped, run.steps, False, run.max_tilt_deg,
                         run.spill_fraction, slosh_ratio(), tcp_poses), record
    slosh = slosh_ratio()
    result = Execution(True, "accepted", "passed every screen", run.steps, run.success,
                       run.max_tilt_deg, run.spill_fraction, slosh, tcp_poses)
    if not settings.enabled:
        result.reason = "screens disabled"
    elif run.spill_fraction > settings.max_spill_fraction:
        result.accepted, result.stage = False, "fluid_screen"
        result.reason = f"spilled {100 * run.spill_fraction:.1f}% of the liquid"
    elif slosh > settings.max_slosh_ratio:
        result.accepted, result.stage = False, "fluid_screen"
        result.reason = f"sloshed to {100 * slosh:.0f}% of the freeboard"
    elif not run.success:
        result.accepted, result.stage = False, "task"
        result.reason = "the task's success check failed (placed, upright, released, static)"
    return result, record
