"""The stability-aware demonstration pipeline, episode by episode, in parallel processes.

Per episode (one config of the split, one seed): capture the cup's point cloud -> propose
antipodal grasps -> judge them -> plan the best judged grasps (several place poses each) ->
execute the cheapest plans in the simulator with the liquid, screening tilt and fluid -> record
the first accepted execution with ManiSkill's ``RecordEpisode``.

Output (``out``):
- ``episodes/ep_NNNNN.h5|json``: one ManiSkill trajectory file per accepted episode, written as
  soon as it is accepted, so an interrupted run loses at most the episodes in flight;
- ``log.jsonl``: one line per finished episode, accepted or not, with every rejection (stage and
  reason); episodes already in it are skipped on resume;
- ``trajectory.h5|json``: all accepted episodes merged with ManiSkill's merge tool;
- ``summary.json``: acceptance per stage, rejection reasons, demos per hour.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from fmb_tasks.datagen.grasps import (
    SamplerSettings,
    estimate_normals,
    sample_antipodal_grasps,
    select_diverse,
    voxel_downsample,
)
from fmb_tasks.datagen.judges import JUDGES, make_judge
from fmb_tasks.datagen.planner import PlanningError, TransportPlanner
from fmb_tasks.datagen.scene import capture_object_cloud, scene_geometry
from fmb_tasks.datagen.screening import ScreenSettings, execute_plan
from fmb_tasks.splits import SPLITS, check_split, num_configs

ENV_ID = "FMB-CupTransport-v1"
CONTROL_MODE = "pd_joint_pos"
STAGES = ("proposal", "judge", "planning", "tilt_screen", "fluid_screen", "task")


@dataclass(frozen=True)
class GenerationSettings:
    split: str = "train"
    num_episodes: int = 10
    seed: int = 0
    filter: bool = True  # tilt and fluid screens; False gives the "w/o Traj. Filter" set
    judge: str = "geometric"
    judge_url: str | None = None
    judge_model: str | None = None
    judge_timeout: float = 30.0
    grasps_to_plan: int = 4  # judged grasps (in judge order) that get motion plans
    max_executions: int = 3  # screened executions per episode before giving up
    particle_spacing: float = 0.005
    save_video: bool = False

    def validate(self) -> None:
        check_split(self.split)
        if self.num_episodes < 1:
            raise ValueError(f"num_episodes must be >= 1, got {self.num_episodes}")
        if self.judge not in JUDGES:
            raise ValueError(f"unknown judge {self.judge!r}; valid judges: {', '.join(JUDGES)}")
        if self.grasps_to_plan < 1 or self.max_executions < 1:
            raise ValueError("grasps_to_plan and max_executions must be >= 1")

    def episode(self, index: int) -> tuple[int, int]:
        """(config_index, seed) of episode ``index``: configs cycle, seeds are unique."""
        return index % num_configs(self.split), self.seed + index


@dataclass
class EpisodeLog:
    index: int
    config_index: int
    seed: int
    accepted: bool
    stage: str  # where it ended: "accepted" or the stage of the last rejection
    reason: str
    counts: dict[str, int] = field(default_factory=dict)  # per-stage in/out counts
    rejections: list[dict[str, str]] = field(default_factory=list)
    seconds: float = 0.0
    file: str | None = None


class _KeepEnvOpen(gym.Wrapper):
    """Lets a per-episode ``RecordEpisode`` close its files without closing the shared env."""

    def close(self) -> None:
        pass


def _reject_reason_class(reason: str) -> str:
    return reason.split(":")[0]


class DemoGenerator:
    """One worker's env, planner and judge; generates episodes one at a time."""

    def __init__(self, settings: GenerationSettings, out: Path) -> None:
        self.settings = settings
        self.out = Path(out)
        self.env = gym.make(ENV_ID, split=settings.split, obs_mode="state",
                            control_mode=CONTROL_MODE, render_mode="rgb_array",
                            particle_spacing=settings.particle_spacing, max_episode_steps=300)
        self.env.reset(seed=0, options={"config_index": 0})
        self.planner = TransportPlanner(self.env)
        self.judge = make_judge(settings.judge, settings.judge_url, settings.judge_model,
                                timeout=settings.judge_timeout)
        self.screen = ScreenSettings(enabled=settings.filter)

    def close(self) -> None:
        self.env.close()

    def _propose(self, rng: np.random.Generator):
        cloud = capture_object_cloud(self.env, self.env.unwrapped.cup)
        points, views = voxel_downsample(cloud.points, 0.003, cloud.viewpoints)
        normals = estimate_normals(points, views)
        candidates = sample_antipodal_grasps(points, normals, rng, SamplerSettings())
        return cloud, select_diverse(candidates, rng)

    def generate(self, index: int) -> EpisodeLog:
        start_time = time.time()
        config_index, seed = self.settings.episode(index)
        log = EpisodeLog(index, config_index, seed, False, "proposal", "", counts=Counter())
        rng = np.random.default_rng([self.settings.seed, index])
        reset_kwargs = dict(seed=seed, options={"config_index": config_index})
        self.env.reset(**reset_kwargs)
        base = self.env.unwrapped
        geometry = scene_geometry(self.env)
        start_qpos = base.agent.robot.get_qpos()[0].cpu().numpy().astype(np.float64)
        cloud, candidates = self._propose(rng)
        log.counts["proposals"] = len(candidates)
        if not candidates:
            return self._finish(log, "proposal", "no antipodal grasp found", start_time)

        verdicts = [(self.judge.judge(c, geometry, cloud), c) for c in candidates]
        for verdict, _ in verdicts:
            if not verdict.accept:
                log.rejections.append(dict(stage="judge", reason=verdict.reason))
        judged = sorted([(v, c) for v, c in verdicts if v.accept], key=lambda vc: -vc[0].confidence)
        log.counts["judge_accepted"] = len(judged)
        if not judged:
            return self._finish(log, "judge", "the judge rejected every grasp", start_time)

        plans = []
        for verdict, candidate in judged:
            if len(plans) >= self.settings.grasps_to_plan:
                break
            log.counts["plans_tried"] += 1
            try:
                plans.append((self.planner.plan(candidate, geometry, start_qpos, rng), verdict))
            except PlanningError as error:
                log.rejections.append(dict(stage="planning", reason=str(error)))
        log.counts["plans_found"] = len(plans)
        if not plans:
            return self._finish(log, "planning", "no feasible plan for any judged grasp",
                                start_time)
        plans.sort(key=lambda pv: pv[0].cost)

        for plan, verdict in plans[: self.settings.max_executions]:
            log.counts["executions"] += 1
            name = f"ep_{index:05d}"
            recorder = self._recorder(name)
            recorder.reset(**reset_kwargs)
            execution = execute_plan(recorder, plan, self.screen, geometry.rim_height)
            if not execution.accepted:
                log.rejections.append(dict(stage=execution.stage, reason=execution.reason))
                recorder.flush_trajectory(save=False)
                recorder.close()
                self._remove(name)
                continue
            recorder.flush_trajectory(save=True)
            grasp_step, place_step = plan.step_of("close"), plan.step_of("release")
            metadata = dict(
                keyframes=[
                    dict(name="grasp", step=grasp_step,
                         tcp_pose=execution.tcp_poses[grasp_step - 1]),
                    dict(name="place", step=place_step,
                         tcp_pose=execution.tcp_poses[place_step - 1])],
                planned_keyframes=dict(grasp=plan.grasp_pose.tolist(),
                                       place=plan.place_pose.tolist()),
                instruction=base.episode_configs[0].instruction,
                split=self.settings.split,
                config_index=config_index,
                scene=asdict(base.episode_configs[0].scene),
                cup_instance=base.episode_configs[0].cup_instance,
                cup=asdict(base.episode_configs[0].cup),
                fill_height=geometry.fill_height,
                judge=self.judge.name,
                judge_verdict=dict(confidence=verdict.confidence, reason=verdict.reason),
                filtered=self.settings.filter,
                screening=execution.summary(),
                plan=dict(cost=plan.cost, steps=plan.num_steps, carry_peak=plan.carry_peak,
                          segments={s.name: plan.step_of(s.name) for s in plan.segments}),
            )
            recorder._json_data["episodes"][-1]["fmb"] = metadata  # noqa: SLF001
            recorder.close()  # writes the json with our metadata and closes the h5 file
            log.accepted, log.stage, log.reason = True, "accepted", execution.reason
            log.file = f"episodes/{name}.h5"
            return self._finish(log, None, None, start_time)
        last = log.rejections[-1]
        return self._finish(log, last["stage"], last["reason"], start_time)

    def _recorder(self, name: str):
        from mani_skill.utils.wrappers.record import RecordEpisode

        screens = "tilt and fluid screens" if self.settings.filter else "no screens"
        return RecordEpisode(_KeepEnvOpen(self.env), output_dir=str(self.out / "episodes"),
                             trajectory_name=name, save_trajectory=True,
                             save_video=self.settings.save_video, video_fps=20,
                             save_on_reset=False, record_reward=True,
                             source_type="motionplanning",
                             source_desc=f"FMB pipeline: antipodal proposals, {self.judge.name} "
                                         f"judge, mplib + TOPP-RA S-curve, {screens}")

    def _remove(self, name: str) -> None:
        for suffix in (".h5", ".json", ".mp4"):
            (self.out / "episodes" / f"{name}{suffix}").unlink(missing_ok=True)

    @staticmethod
    def _finish(log: EpisodeLog, stage: str | None, reason: str | None,
                start_time: float) -> EpisodeLog:
        if stage is not None:
            log.stage, log.reason = stage, reason or ""
        log.counts = dict(log.counts)
        log.seconds = time.time() - start_time
        return log


_WORKER: dict[str, Any] = {}


def _worker_generate(job: tuple[GenerationSettings, str, int]) -> EpisodeLog:
    settings, out, index = job
    if _WORKER.get("key") != (settings, out):
        if "generator" in _WORKER:
            _WORKER["generator"].close()
        _WORKER.update(key=(settings, out), generator=DemoGenerator(settings, Path(out)))
    generator: DemoGenerator = _WORKER["generator"]
    try:
        return generator.generate(index)
    except Exception as error:  # noqa: BLE001 - logged per episode, the run goes on
        # A crash in one episode (a solver or simulator error) must not end a long run; it is
        # logged with its type and message, counted in the summary, and retried on resume
        # only if the log line is removed.
        generator._remove(f"ep_{index:05d}")
        config_index, seed = settings.episode(index)
        return EpisodeLog(index, config_index, seed, False, "error",
                          f"{type(error).__name__}: {error}")


def _load_log(path: Path) -> dict[int, EpisodeLog]:
    done: dict[int, EpisodeLog] = {}
    if path.exists():
        for line in path.read_text().splitlines():
            if line.strip():
                data = json.loads(line)
                done[data["index"]] = EpisodeLog(**data)
    return done


def summarize(logs: list[EpisodeLog], settings: GenerationSettings,
              wall_seconds: float, num_workers: int) -> dict[str, Any]:
    """Acceptance per stage, rejection reasons and throughput of a run."""
    counts: Counter = Counter()
    for log in logs:
        counts.update(log.counts)
    reasons = Counter(f"{r['stage']}: {_reject_reason_class(r['reason'])}"
                      for log in logs for r in log.rejections)
    ended = Counter(log.stage for log in logs)
    accepted = sum(log.accepted for log in logs)
    worker_seconds = sum(log.seconds for log in logs)
    return dict(
        settings=asdict(settings),
        episodes=len(logs),
        accepted=accepted,
        acceptance_rate=accepted / max(len(logs), 1),
        episodes_ended_at=dict(ended),
        stage_counts=dict(
            grasp_proposals=counts["proposals"],
            judge_accepted=counts["judge_accepted"],
            plans_tried=counts["plans_tried"],
            plans_found=counts["plans_found"],
            executions=counts["executions"],
        ),
        rejection_reasons=dict(reasons.most_common()),
        seconds_per_episode=worker_seconds / max(len(logs), 1),
        demos_per_hour_per_worker=3600 * accepted / max(worker_seconds, 1e-9),
        wall_seconds=wall_seconds,
        num_workers=num_workers,
        demos_per_hour=3600 * accepted / max(wall_seconds, 1e-9),
    )


def merge_episodes(out: Path, logs: list[EpisodeLog]) -> Path | None:
    """Merge accepted episode files (in episode order) into ``out/trajectory.h5``."""
    from mani_skill.trajectory.merge_trajectory import merge_trajectories

    files = [str(out / log.file) for log in sorted(logs, key=lambda lg: lg.index)
             if log.accepted and log.file]
    if not files:
        return None
    target = out / "trajectory.h5"
    merge_trajectories(str(target), files)
    return target


def generate(settings: GenerationSettings, out: Path, num_workers: int = 1,
             progress: bool = True) -> dict[str, Any]:
    """Generate ``settings.num_episodes`` episodes into ``out`` (resumable)."""
    from tqdm import tqdm

    settings.validate()
    if num_workers < 1:
        raise ValueError(f"num_workers must be >= 1, got {num_workers}")
    out = Path(out)
    (out / "episodes").mkdir(parents=True, exist_ok=True)
    config_path = out / "generation.json"
    if config_path.exists():
        previous = json.loads(config_path.read_text())
        mine = json.loads(json.dumps(asdict(settings)))
        changed = {k for k in mine if k != "num_episodes" and previous.get(k) != mine[k]}
        if changed:
            raise ValueError(f"{out} holds a run with different settings ({sorted(changed)}); "
                             f"use another --out or the same settings to resume")
    config_path.write_text(json.dumps(asdict(settings), indent=2))
    log_path = out / "log.jsonl"
    done = _load_log(log_path)
    todo = [i for i in range(settings.num_episodes) if i not in done]
    start = time.time()
    new_logs: list[EpisodeLog] = []
    jobs = [(settings, str(out), i) for i in todo]
    with log_path.open("a") as sink, tqdm(total=settings.num_episodes, initial=len(done),
                                          desc="demos", disable=not progress) as bar:
        def record(log: EpisodeLog) -> None:
            sink.write(json.dumps(asdict(log)) + "\n")
            sink.flush()
            new_logs.append(log)
            accepted = sum(lg.accepted for lg in [*done.values(), *new_logs])
            bar.set_postfix(accepted=accepted)
            bar.update(1)

        if num_workers > 1 and len(jobs) > 1:
            with mp.get_context("spawn").Pool(num_workers) as pool:
                for log in pool.imap_unordered(_worker_generate, jobs):
                    record(log)
        else:
            for job in jobs:
                record(_worker_generate(job))
    logs = [lg for lg in [*done.values(), *new_logs] if lg.index < settings.num_episodes]
    summary = summarize(logs, settings, time.time() - start, num_workers)
    summary["wall_seconds_note"] = "this invocation only; earlier resumed runs not included"
    merged = merge_episodes(out, logs)
    summary["trajectory"] = str(merged) if merged else None
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


__all__ = ["GenerationSettings", "DemoGenerator", "generate", "summarize", "SPLITS", "STAGES"]
