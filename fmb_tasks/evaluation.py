"""The benchmark protocol: run a policy over fixed configs of each split and several seeds.

Metrics follow the paper: SR is the percentage of all trials that succeed (grasped, carried,
placed upright, released, spill below 5%); OE, MTA and TS are averaged over successful trials
only. Each is computed per (split, seed) and then reported as mean and standard deviation
across seeds. Episodes are written one JSON line each as they finish, so an interrupted run
resumes where it stopped.
"""

from __future__ import annotations

import csv
import json
import shlex
import subprocess
import sys
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from fluid import DEFAULT_SCHEME
from fluid import SCHEMES as LIQUID_SCHEMES
from fmb_tasks import ENV_ID
from fmb_tasks.contact_sheet import snapshot_steps, thumbnail, write_strip
from fmb_tasks.envs.cup_transport import SPILL_TOLERANCE
from fmb_tasks.episode import EpisodeRun, first, recorded, run_episode
from fmb_tasks.jobs import JsonlLog, check_backend, run_jobs
from fmb_tasks.report import aggregate, markdown_table, stored_settings
from fmb_tasks.splits import EVAL_SPLITS, check_split, num_configs


@dataclass(frozen=True)
class EvalSettings:
    policy: str
    splits: tuple[str, ...] = EVAL_SPLITS
    num_configs: int = 50
    seeds: tuple[int, ...] = (0, 1, 2)
    obs_mode: str = "state"
    max_steps: int = 300
    fluid: bool = True
    liquid_scheme: str = DEFAULT_SCHEME  # the env's liquid solver (fluid.SCHEMES)
    # Camera resolution (px, square) of rgbd / pointcloud observations: a policy trained on
    # demos recorded at one size should be evaluated at it. None = the env's default (128).
    camera_size: int | None = None
    # Keyword options for make_policy (e.g. goal="planner", ensemble=False, latency_s=0.1).
    policy_options: dict[str, Any] = field(default_factory=dict)
    # End a trial once its outcome cannot change (``Settle``): success held this many control
    # steps, or the spill past the success threshold. 0 runs every trial for max_steps.
    settle_steps: int = 20
    # ManiSkill's evaluation conventions, recorded in the output.
    sim_backend: str = "physx_cpu"
    ignore_terminations: bool = True
    reconfiguration_freq: int = 1

    def validate(self) -> None:
        for split in self.splits:
            check_split(split)
            if split == "train":
                raise ValueError("evaluate on in_domain, ood_object, ood_scene or "
                                 "ood_object_scene, not on the training split")
        if not 1 <= self.num_configs <= min(num_configs(s) for s in self.splits):
            raise ValueError(f"num_configs must be in 1..50, got {self.num_configs}")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"need one or more distinct seeds, got {list(self.seeds)}")
        if self.liquid_scheme not in LIQUID_SCHEMES:
            raise ValueError(f"unknown liquid_scheme {self.liquid_scheme!r}; valid: "
                             f"{list(LIQUID_SCHEMES)}")
        if self.settle_steps < 0:
            raise ValueError(f"settle_steps must be >= 0 (0: run max_steps), got "
                             f"{self.settle_steps}")
        if self.camera_size is not None and self.camera_size < 16:
            raise ValueError(f"camera_size must be >= 16 px, got {self.camera_size}")
        if self.sim_backend != "physx_cpu":
            raise ValueError(f"sim_backend {self.sim_backend!r} is not supported by the "
                             "evaluation tool yet; valid: 'physx_cpu'")


@dataclass
class EpisodeOutcome:
    split: str
    seed: int
    config_index: int
    success: bool
    spill_fraction: float
    orientation_error: float
    max_tilt_deg: float
    trajectory_smoothness: float
    steps: int
    cup_instance: str = ""
    video: str | None = None
    # How far a failed trial got: the cup was grasped at some step; the cup rests on the
    # platform at the end, upright or not.
    grasped: bool = False
    placed: bool = False
    frames: str | None = None  # PNG strip of snapshots, kept for failed trials
    # Why the trial ended before max_steps ("success held", "spilled"; ``Settle``), or None.
    settled: str | None = None

    @property
    def key(self) -> tuple[str, int, int]:
        return (self.split, self.seed, self.config_index)


@dataclass
class _Job:
    settings: EvalSettings
    split: str
    seed: int
    config_index: int
    make_policy: Callable[..., Any]
    video_dir: str | None = None
    frames_dir: str | None = None  # keep snapshots of a failed trial here
    failure_frames: int = 0


_WORKER_ENV: dict[str, Any] = {}  # this process's env, kept between trials


#: Settings younger than some stored runs, with the value those runs ran with.
SETTINGS_ADDED_LATER: dict[str, Any] = {"liquid_scheme": "pbf", "settle_steps": 0}


class Settle:
    """A step hook that ends a trial once its outcome is settled, so that a trial does not
    spend the rest of ``max_steps`` on a cup standing still.

    * **Success** held for ``hold`` consecutive control steps: the cup is placed, upright and
      resting, the gripper open and the robot static, the whole time.
    * **Spill** at or past the success threshold: spilled particles never return to the cup,
      so the trial cannot succeed any more.

    The running metrics of a trial ended on success are carried to ``max_steps`` as if the
    rest were spent standing still: no further jerk (TS averages over all steps) and the
    cup's current tilt for the orientation error. ``benchmarks/bench_eval.py`` measures the
    outcomes and metrics of both protocols on the same configs.
    """

    def __init__(self, hold: int, max_steps: int, spill_tolerance: float) -> None:
        self.hold, self.max_steps, self.spill_tolerance = hold, max_steps, spill_tolerance
        self.streak = 0

    def __call__(self, step: int, action: Any, obs: Any, reward: Any, terminated: Any,
                 truncated: Any, info: dict) -> str | None:
        if float(first(info["spill_fraction"])) >= self.spill_tolerance:
            return "spilled"
        self.streak = self.streak + 1 if bool(first(info["success"])) else 0
        return "success held" if self.streak >= self.hold else None

    def extrapolate(self, run: EpisodeRun, control_dt: float) -> dict[str, float]:
        """OE and TS of ``run`` carried to ``max_steps`` (see the class docstring)."""
        rest = self.max_steps - run.steps
        if run.stopped != "success held" or rest <= 0:
            return {}
        jerk_samples = max(run.steps - JERK_WARMUP_STEPS, 1)
        return {"orientation_error": run.orientation_error
                + float(first(run.info["tilt_rad"])) * rest * control_dt,
                "trajectory_smoothness": run.trajectory_smoothness * jerk_samples
                / max(self.max_steps - JERK_WARMUP_STEPS, 1)}


# TS is a mean over the control steps that have three earlier TCP samples for the jerk.
JERK_WARMUP_STEPS = 3


def _worker_env(kwargs: dict[str, Any]) -> Any:
    """This process's env for ``kwargs``, kept between trials: a new env means a new liquid
    solver, and Taichi compiles kernels per solver (seconds each time)."""
    import gymnasium as gym

    key = json.dumps(kwargs, sort_keys=True)
    if _WORKER_ENV.get("key") != key:
        if "env" in _WORKER_ENV:
            _WORKER_ENV["env"].close()
        _WORKER_ENV.update(key=key, env=gym.make(ENV_ID, **kwargs))
    return _WORKER_ENV["env"]


def run_trial(job: _Job) -> EpisodeOutcome:
    """One trial (CPU backend: one env per process, kept between trials without video)."""
    import gymnasium as gym

    settings = job.settings
    policy = job.make_policy(settings.policy, **settings.policy_options)
    name = f"{job.split}_cfg{job.config_index:02d}_seed{job.seed}"
    kwargs = dict(split=job.split, obs_mode=settings.obs_mode, control_mode=policy.control_mode,
                  sim_backend=settings.sim_backend,
                  fluid=settings.fluid, liquid_scheme=settings.liquid_scheme,
                  max_episode_steps=settings.max_steps,
                  reconfiguration_freq=settings.reconfiguration_freq)
    if settings.camera_size is not None:
        kwargs["sensor_configs"] = dict(width=settings.camera_size, height=settings.camera_size)
    reset_kwargs = dict(seed=job.seed, options={"config_index": job.config_index})
    # With ignore_terminations (the default) success is judged when the trial ends: at
    # max_steps, as ManiSkill's evaluation does, or once the outcome is settled.
    episode = dict(max_steps=settings.max_steps, reset_kwargs=reset_kwargs,
                   stop_on_termination=not settings.ignore_terminations)
    settle = (Settle(settings.settle_steps, settings.max_steps, SPILL_TOLERANCE)
              if settings.settle_steps else None)
    video = frames = None
    snapshots: list[np.ndarray] = []
    snapshot_at: set[int] = set()
    if job.failure_frames and not job.video_dir:
        kwargs["render_mode"] = "rgb_array"
        snapshot_at = set(snapshot_steps(settings.max_steps, job.failure_frames))

    def on_step(step: int, *args: Any) -> str | None:
        if step in snapshot_at:
            snapshots.append(thumbnail(env.render()))
        return settle(step, *args) if settle is not None else None

    if job.video_dir:
        env = gym.make(ENV_ID, render_mode="rgb_array", **kwargs)
        with recorded(env, Path(job.video_dir), name, trajectory=False, video=True,
                      max_steps=settings.max_steps) as wrapped:
            run = run_episode(wrapped, policy, on_step=on_step, **episode)
            config = wrapped.unwrapped.episode_configs[0]
        target = Path(job.video_dir) / f"{name}.mp4"
        video = str(target) if target.exists() else None
    else:
        env = _worker_env(kwargs)
        run = run_episode(env, policy, on_step=on_step, **episode)
        config = env.unwrapped.episode_configs[0]
        if snapshots and not run.success:
            frames = str(write_strip(snapshots, Path(job.frames_dir) / f"{name}.png"))
    metrics = dict(orientation_error=run.orientation_error,
                   trajectory_smoothness=run.trajectory_smoothness)
    if settle is not None:
        metrics.update(settle.extrapolate(run, env.unwrapped.control_dt))
    return EpisodeOutcome(
        split=job.split, seed=job.seed, config_index=job.config_index, success=run.success,
        spill_fraction=run.spill_fraction, max_tilt_deg=run.max_tilt_deg, **metrics,
        steps=run.steps, cup_instance=config.cup_instance, video=video,
        grasped=run.ever_grasped, placed=run.placed, frames=frames, settled=run.stopped)


def provenance() -> dict[str, str]:
    """Where a run comes from: the code's commit ("+dirty" with uncommitted changes to code,
    models or settings; edited docs do not count), the command line and the UTC date, for
    the captions of generated tables."""
    root = Path(__file__).resolve().parent.parent

    def git(*args: str) -> str:
        try:
            return subprocess.run(["git", *args], cwd=root, capture_output=True, text=True,
                                  timeout=10).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""

    commit = git("rev-parse", "--short", "HEAD") or "unknown"
    if git("status", "--porcelain", "--untracked-files=no", "--", "*.py", "*.json", "*.toml",
           "*.sh"):
        commit += "+dirty"
    return {"commit": commit, "command": shlex.join(["python", *sys.argv]),
            "date": datetime.now(UTC).strftime("%Y-%m-%d")}


def _outcome_key(record: dict[str, Any]) -> tuple[str, int, int]:
    return (record["split"], record["seed"], record["config_index"])


def evaluate(settings: EvalSettings, out: Path, make_policy: Callable[..., Any],
             num_workers: int = 1, videos_per_split: int = 2,
             failure_frames: int = 6, backend: str = "local",
             ray_address: str | None = None) -> dict[str, Any]:
    """Run (or resume) the evaluation and write results.json, table.md and episodes.csv.
    Trials without a video that fail keep ``failure_frames`` snapshots of the human camera
    (``out/frames/*.png``, for ``scripts/failure_report.py --contact-sheet``; 0 = none).

    ``make_policy(settings.policy, **settings.policy_options)`` builds the policy in each
    worker (``policies.registry.make_policy``); it must be a module-level function, so that
    spawned workers can import it."""
    from tqdm import tqdm

    settings.validate()
    check_backend(backend)
    out.mkdir(parents=True, exist_ok=True)
    settings_file = out / "settings.json"
    if settings_file.exists():
        # A setting added after a run was made has its default there; a renamed one its
        # value under today's name.
        previous = SETTINGS_ADDED_LATER | stored_settings(json.loads(settings_file.read_text()))
        if previous != json.loads(json.dumps(asdict(settings))):
            raise ValueError(f"{out} holds a run with other settings ({previous}); "
                             "use another --out directory")
    settings_file.write_text(json.dumps(asdict(settings), indent=2))
    provenance_file = out / "provenance.json"
    if not provenance_file.exists():  # the run's first start; a resume keeps it
        provenance_file.write_text(json.dumps(provenance(), indent=2))
    log = JsonlLog(out / "episodes.jsonl", key=_outcome_key)
    done = {key: EpisodeOutcome(**record) for key, record in log.load().items()}
    jobs = []
    for split in settings.splits:
        for seed in settings.seeds:
            for index in range(settings.num_configs):
                if (split, seed, index) in done:
                    continue
                video = (str(out / "videos" / split) if seed == settings.seeds[0]
                         and index < videos_per_split else None)
                jobs.append(_Job(settings, split, seed, index, make_policy, video,
                                 str(out / "frames"), failure_frames))
    if jobs:
        with tqdm(total=len(jobs), desc=f"eval {settings.policy}", unit="trial") as bar:
            def record(_job: _Job, outcome: EpisodeOutcome) -> None:
                log.append(asdict(outcome))
                done[outcome.key] = outcome
                bar.update()

            # Spawned workers: the CPU simulator allows one env per process.
            run_jobs(jobs, run_trial, num_workers, record, backend=backend,
                     ray_address=ray_address)
    wanted = [done[(s, seed, i)] for s in settings.splits for seed in settings.seeds
              for i in range(settings.num_configs)]
    aggregates = aggregate(wanted)
    results = {"method": settings.policy, "settings": asdict(settings),
               "provenance": json.loads(provenance_file.read_text()),
               "aggregates": aggregates, "episodes": [asdict(o) for o in wanted]}
    (out / "results.json").write_text(json.dumps(results, indent=2))
    (out / "table.md").write_text(markdown_table(settings.policy, aggregates) + "\n")
    with (out / "episodes.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(asdict(wanted[0])))
        writer.writeheader()
        writer.writerows(asdict(o) for o in wanted)
    return results
