"""The stability-aware demonstration pipeline, episode by episode, in parallel processes.

Per episode (one config of the split, one seed): capture the cup's point cloud -> propose
antipodal grasps -> judge them -> plan the best judged grasps (several place poses each) ->
execute the cheapest plans in the simulator with the liquid and without observations,
screening tilt and fluid -> render the training observations of the first accepted execution
from its recorded env states and write it (``fmb_tasks.datagen.recording``).

Output (``out``, by default under ``$FMB_DATA_DIR``):
- ``episodes/ep_NNNNN.h5|json``: one ManiSkill trajectory file per accepted episode (actions,
  observations of the chosen obs mode, env states), written complete or not at all;
- ``log.jsonl``: one line per finished episode, accepted or not, with every rejection (stage and
  reason) and the seconds per stage; episodes already in it are skipped on resume;
- ``trajectory.h5|json``: all accepted episodes merged with ManiSkill's merge tool;
- ``summary.json``: acceptance per stage, rejection reasons, demos per hour;
- ``manifest.json``: split, counts, settings, observation keys and the code commits.
"""

from __future__ import annotations

import errno
import json
import os
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from fmb_tasks import ENV_ID, data_home
from fmb_tasks.datagen.grasp_planning import plan_grasps
from fmb_tasks.datagen.judges import JUDGES, make_judge
from fmb_tasks.datagen.planner import TransportPlanner, check_carry, planner_settings
from fmb_tasks.datagen.recording import (
    ExecutionRecord,
    check_obs_mode,
    observation_shapes,
    observations_off,
    render_observations,
    write_trajectory,
)
from fmb_tasks.datagen.scene import scene_geometry
from fmb_tasks.datagen.screening import ScreenSettings, execute_plan
from fmb_tasks.datagen.stage_clock import StageClock
from fmb_tasks.jobs import JsonlLog, check_backend, run_jobs
from fmb_tasks.splits import SPLITS, check_split, num_configs

CONTROL_MODE = "pd_joint_pos"
STAGES = ("proposal", "judge", "planning", "tilt_screen", "fluid_screen", "task")
# Free space a run asks for before it starts, per demo still to write (rgbd at 128 is the
# largest common case), and a floor.
_BYTES_PER_DEMO = 8_000_000
_MIN_FREE_BYTES = 200_000_000


@dataclass(frozen=True)
class GenerationSettings:
    split: str = "train"
    num_episodes: int = 10
    seed: int = 0
    filter: bool = True  # tilt and fluid screens; False gives the "w/o Traj. Filter" set
    carry_timing: str = "fluid-aware"  # planner.CARRY_TIMINGS; "kinematic": no tilt bound
    carry_path: str = "cartesian"  # planner.CARRY_PATHS; "joint": the cup tilts on the way
    judge: str = "geometric"
    judge_url: str | None = None
    judge_model: str | None = None
    judge_timeout: float = 30.0
    grasps_to_plan: int = 4  # judged grasps (in judge order) that get motion plans
    max_executions: int = 3  # screened executions per episode before giving up
    particle_spacing: float = 0.005
    obs_mode: str = "rgbd"  # observations recorded with each accepted demo
    camera_size: int = 64  # both cameras, square (rgbd and pointcloud)
    fluid_state_every: int = 10  # control steps between stored liquid states
    save_video: bool = False

    def validate(self) -> None:
        check_split(self.split)
        check_obs_mode(self.obs_mode, self.camera_size)
        if self.num_episodes < 1:
            raise ValueError(f"num_episodes must be >= 1, got {self.num_episodes}")
        if self.judge not in JUDGES:
            raise ValueError(f"unknown judge {self.judge!r}; valid judges: {', '.join(JUDGES)}")
        if self.grasps_to_plan < 1 or self.max_executions < 1:
            raise ValueError("grasps_to_plan and max_executions must be >= 1")
        if self.fluid_state_every < 1:
            raise ValueError(f"fluid_state_every must be >= 1, got {self.fluid_state_every}")
        check_carry(self.carry_timing, self.carry_path)

    def episode(self, index: int) -> tuple[int, int]:
        """(config_index, seed) of episode ``index``: configs cycle, seeds are unique."""
        return index % num_configs(self.split), self.seed + index

    def env_kwargs(self) -> dict[str, Any]:
        kwargs: dict[str, Any] = dict(split=self.split, obs_mode=self.obs_mode,
                                      control_mode=CONTROL_MODE,
                                      particle_spacing=self.particle_spacing,
                                      max_episode_steps=300)
        if self.obs_mode in ("rgbd", "pointcloud"):
            kwargs["sensor_configs"] = dict(width=self.camera_size, height=self.camera_size)
        if self.save_video:
            kwargs["render_mode"] = "rgb_array"
        return kwargs


# Settings renamed since some datasets were made: old name -> new name (read, never written).
RENAMED_SETTINGS = {"image_size": "camera_size"}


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
    stage_seconds: dict[str, float] = field(default_factory=dict)  # wall time per stage


class DiskFullError(OSError):
    """No space left for an accepted demo: the run stops (and resumes when rerun)."""


def _reject_reason_class(reason: str) -> str:
    return reason.split(":")[0]


def episode_name(index: int) -> str:
    return f"ep_{index:05d}"


class DemoGenerator:
    """One worker's env, planner and judge; generates episodes one at a time."""

    def __init__(self, settings: GenerationSettings, out: Path) -> None:
        self.settings = settings
        self.out = Path(out)
        (self.out / "episodes").mkdir(parents=True, exist_ok=True)
        self.env = gym.make(ENV_ID, **settings.env_kwargs())
        with observations_off(self.env):
            self.env.reset(seed=0, options={"config_index": 0})
        self.planner = TransportPlanner(
            self.env, planner_settings(settings.carry_timing, settings.carry_path))
        self.judge = make_judge(settings.judge, settings.judge_url, settings.judge_model,
                                timeout=settings.judge_timeout)
        self.screen = ScreenSettings(enabled=settings.filter)
        self.clock = StageClock()

    def close(self) -> None:
        self.env.close()

    def generate(self, index: int) -> EpisodeLog:
        start_time = time.time()
        self.clock.take()
        self.planner.clock.take()
        config_index, seed = self.settings.episode(index)
        log = EpisodeLog(index, config_index, seed, False, "proposal", "", counts=Counter())
        rng = np.random.default_rng([self.settings.seed, index])
        reset_kwargs = dict(seed=seed, options={"config_index": config_index})
        with self.clock("reset"), observations_off(self.env):
            self.env.reset(**reset_kwargs)
        geometry = scene_geometry(self.env)
        found = plan_grasps(self.env, geometry, self.planner, self.judge, rng,
                            self.settings.grasps_to_plan, self.clock)
        log.counts.update(found.counts)
        log.rejections += found.rejections
        if found.ended_at is not None:
            return self._finish(log, found.ended_at, found.reason, start_time)
        plans = found.plans

        for plan, verdict in plans[: self.settings.max_executions]:
            log.counts["executions"] += 1
            with self.clock("screening"), observations_off(self.env):
                frames: list[np.ndarray] | None = [] if self.settings.save_video else None
                execution, record = execute_plan(
                    self.env, plan, self.screen, geometry.rim_height, reset_kwargs,
                    record_every_fluid=self.settings.fluid_state_every, frames=frames)
            if not execution.accepted:
                log.rejections.append(dict(stage=execution.stage, reason=execution.reason))
                continue
            record.finish()
            name = episode_name(index)
            with self.clock("rendering"):
                observations = render_observations(self.env, record.states)
            with self.clock("writing"):
                self._write(name, record, observations, frames, self._metadata(
                    plan, verdict, execution, config_index, geometry.fill_height), reset_kwargs)
            log.accepted, log.stage, log.reason = True, "accepted", execution.reason
            log.file = f"episodes/{name}.h5"
            return self._finish(log, None, None, start_time)
        last = log.rejections[-1]
        return self._finish(log, last["stage"], last["reason"], start_time)

    def _metadata(self, plan, verdict, execution, config_index: int,
                  fill_height: float) -> dict[str, Any]:
        config = self.env.unwrapped.episode_configs[0]
        grasp_step, place_step = plan.step_of("close"), plan.step_of("release")
        return dict(
            keyframes=[
                dict(name="grasp", step=grasp_step, tcp_pose=execution.tcp_poses[grasp_step - 1]),
                dict(name="place", step=place_step, tcp_pose=execution.tcp_poses[place_step - 1])],
            planned_keyframes=dict(grasp=plan.grasp_pose.tolist(),
                                   place=plan.place_pose.tolist()),
            instruction=config.instruction,
            split=self.settings.split,
            config_index=config_index,
            scene=asdict(config.scene),
            cup_instance=config.cup_instance,
            cup=asdict(config.cup),
            fill_height=fill_height,
            judge=self.judge.name,
            judge_verdict=dict(confidence=verdict.confidence, reason=verdict.reason),
            filtered=self.settings.filter,
            screening=execution.summary(),
            plan=dict(cost=plan.cost, steps=plan.num_steps, carry_peak=plan.carry_peak,
                      segments={s.name: plan.step_of(s.name) for s in plan.segments}),
            fluid_state_every=self.settings.fluid_state_every,
        )

    def _write(self, name: str, record: ExecutionRecord, observations: Any,
               frames: list[np.ndarray] | None, metadata: dict[str, Any],
               reset_kwargs: dict[str, Any]) -> None:
        screens = "tilt and fluid screens" if self.settings.filter else "no screens"
        folder = self.out / "episodes"
        if frames:
            import imageio.v2 as imageio

            imageio.mimwrite(folder / f"{name}.mp4", frames, fps=20)
        try:
            write_trajectory(
                folder / f"{name}.h5", self.env, record, observations,
                dict(reset_kwargs=reset_kwargs, fmb=metadata), source_type="motionplanning",
                source_desc=f"FMB pipeline: antipodal proposals, {self.judge.name} judge, "
                            f"mplib + TOPP-RA S-curve, {screens}")
        except OSError as error:
            self._remove(name)
            if error.errno == errno.ENOSPC:
                raise DiskFullError(f"the disk under {folder} is full; free space and rerun "
                                    f"the same command to resume") from None
            raise

    def _remove(self, name: str) -> None:
        for suffix in (".h5", ".json", ".mp4", ".tmp.h5", ".tmp.json"):
            (self.out / "episodes" / f"{name}{suffix}").unlink(missing_ok=True)

    def _finish(self, log: EpisodeLog, stage: str | None, reason: str | None,
                start_time: float) -> EpisodeLog:
        seconds = self.clock.take()
        scaling = self.planner.clock.take().get("time_scaling", 0.0)
        if scaling:
            # Time scaling runs inside planning; report the two apart.
            seconds["planning"] = round(seconds.get("planning", 0.0) - scaling, 3)
            seconds["time_scaling"] = scaling
        log.stage_seconds = seconds
        if stage is not None:
            log.stage, log.reason = stage, reason or ""
        log.counts = dict(log.counts)
        log.seconds = time.time() - start_time
        return log


_WORKER: dict[str, Any] = {}  # this process's generator, kept between episodes


def _worker_generate(job: tuple[GenerationSettings, str, int]) -> EpisodeLog:
    settings, out, index = job
    if _WORKER.get("key") != (settings, out):
        if "generator" in _WORKER:
            _WORKER["generator"].close()
        _WORKER.update(key=(settings, out), generator=DemoGenerator(settings, Path(out)))
    generator: DemoGenerator = _WORKER["generator"]
    marker = Path(out) / "in_flight" / f"{episode_name(index)}.pid"
    marker.parent.mkdir(exist_ok=True)
    marker.write_text(str(os.getpid()))
    try:
        return generator.generate(index)
    except DiskFullError:
        raise  # ends the run; the next run resumes
    except Exception as error:  # noqa: BLE001 - logged per episode, the run goes on
        return _error_log(generator, settings, index, error)
    finally:
        marker.unlink(missing_ok=True)


def _error_log(generator: DemoGenerator, settings: GenerationSettings, index: int,
               error: Exception) -> EpisodeLog:
    # A crash in one episode (a solver or simulator error) must not end a long run; it is
    # logged with its type and message and counted in the summary.
    generator._remove(episode_name(index))
    config_index, seed = settings.episode(index)
    return EpisodeLog(index, config_index, seed, False, "error",
                      f"{type(error).__name__}: {error}")


def summarize(logs: list[EpisodeLog], settings: GenerationSettings,
              wall_seconds: float, num_workers: int) -> dict[str, Any]:
    """Acceptance per stage, rejection reasons, seconds per stage and throughput of a run."""
    counts: Counter = Counter()
    stage_seconds: Counter = Counter()
    for log in logs:
        counts.update(log.counts)
        stage_seconds.update(log.stage_seconds)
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
        stage_seconds_per_episode={k: v / max(len(logs), 1) for k, v in stage_seconds.items()},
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


def default_out(settings: GenerationSettings) -> Path:
    """``$FMB_DATA_DIR/demos/<split>-<obs mode>[-<size>][-<carry timing>][-joint]
    [-unfiltered]``, the timing named unless it is the default fluid-aware one."""
    size = f"-{settings.camera_size}" if settings.obs_mode in ("rgbd", "pointcloud") else ""
    timing = f"-{settings.carry_timing}" if settings.carry_timing != "fluid-aware" else ""
    timing += "-joint" if settings.carry_path == "joint" else ""
    screens = "" if settings.filter else "-unfiltered"
    return (data_home.data_dir() / "demos"
            / f"{settings.split}-{settings.obs_mode}{size}{timing}{screens}")


def _check_settings(out: Path, settings: GenerationSettings) -> None:
    manifest = data_home.read_manifest(out)
    if manifest is None:
        return
    # A setting added after a dataset was made has its default there; a renamed one its
    # value under today's name.
    stored = {RENAMED_SETTINGS.get(k, k): v for k, v in manifest["settings"].items()}
    previous = json.loads(json.dumps(asdict(GenerationSettings()))) | stored
    mine = json.loads(json.dumps(asdict(settings)))
    changed = sorted(k for k in mine if k != "num_episodes" and previous.get(k) != mine[k])
    if changed:
        raise ValueError(f"{out} holds a run with different settings ({', '.join(changed)}); "
                         f"use another --out or the same settings to resume")


def generate(settings: GenerationSettings, out: Path | None = None, num_workers: int = 1,
             progress: bool = True, backend: str = "local",
             ray_address: str | None = None) -> dict[str, Any]:
    """Generate ``settings.num_episodes`` episodes into ``out`` (resumable), on local worker
    processes or on Ray actors (``backend="ray"``, see ``fmb_tasks.jobs.run_jobs``)."""
    from tqdm import tqdm

    settings.validate()
    check_backend(backend)
    if num_workers < 1:
        raise ValueError(f"num_workers must be >= 1, got {num_workers}")
    out = Path(out) if out is not None else default_out(settings)
    _check_settings(out, settings)
    log_file = JsonlLog(out / "log.jsonl", key=lambda record: record["index"])
    done = {k: EpisodeLog(**v) for k, v in log_file.load().items()}
    todo = [i for i in range(settings.num_episodes) if i not in done]
    data_home.check_writable(out / "episodes", _MIN_FREE_BYTES + _BYTES_PER_DEMO * len(todo))
    data_home.write_manifest(out, "demos", settings.split, asdict(settings),
                             _counts(list(done.values())), finished_run=False)
    for marker in (out / "in_flight").glob("*.pid"):
        marker.unlink()  # left by workers of a run that was killed
    start = time.time()
    new_logs: list[EpisodeLog] = []
    with tqdm(total=settings.num_episodes, initial=len(done), desc="demos",
              disable=not progress) as bar:
        def record(_job: Any, log: EpisodeLog) -> None:
            log_file.append(asdict(log))
            new_logs.append(log)
            accepted = sum(lg.accepted for lg in [*done.values(), *new_logs])
            bar.set_postfix(accepted=accepted)
            bar.update(1)

        run_jobs([(settings, str(out), i) for i in todo], _worker_generate, num_workers, record,
                 backend=backend, ray_address=ray_address)
    logs = sorted((lg for lg in [*done.values(), *new_logs] if lg.index < settings.num_episodes),
                  key=lambda lg: lg.index)
    summary = summarize(logs, settings, time.time() - start, num_workers)
    summary["wall_seconds_note"] = "this invocation only; earlier resumed runs not included"
    merged = merge_episodes(out, logs)
    summary["trajectory"] = str(merged) if merged else None
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    extra = {}
    if merged is not None:
        extra["observations"] = {k: [list(shape), dtype] for k, (shape, dtype)
                                 in observation_shapes(merged).items()}
    data_home.write_manifest(out, "demos", settings.split, asdict(settings), _counts(logs),
                             extra)
    return summary


def _counts(logs: list[EpisodeLog]) -> dict[str, int]:
    return {"episodes": len(logs), "accepted": sum(lg.accepted for lg in logs)}


__all__ = ["GenerationSettings", "DemoGenerator", "generate", "summarize", "default_out",
           "SPLITS", "STAGES"]
