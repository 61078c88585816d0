"""What a demo dataset folder holds, read from its log, manifest and episode files."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from fmb_tasks import data_home
from fmb_tasks.datagen.recording import observation_shapes
from fmb_tasks.datagen.screening import ScreenSettings
from fmb_tasks.envs.cup_transport import CONTROL_FREQ
from fmb_tasks.jobs import JsonlLog


def episode_motion(h5_path: Path, control_dt: float = 1.0 / CONTROL_FREQ
                   ) -> dict[str, Any] | None:
    """How one recorded demo moved the cup and the liquid: its screening record (peak tilt,
    spill, surface rise over the freeboard, task success) and the cup's peak acceleration
    (m/s^2) and jerk (m/s^3) over the transport, from finite differences of the recorded
    cup positions at the control rate.  None for demos recorded without a plan record."""
    meta = json.loads(Path(h5_path).with_suffix(".json").read_text())["episodes"][0]
    fmb = meta.get("fmb", {})
    screening, segments = fmb.get("screening"), fmb.get("plan", {}).get("segments", {})
    if not screening or "transport" not in segments or "release" not in segments:
        return None
    with h5py.File(h5_path, "r") as f:
        cup = np.asarray(next(iter(f.values()))["env_states/actors/cup"][:, :3], np.float64)
    carry = cup[segments["transport"]:segments["release"] + 1]
    accel = np.diff(carry, 2, axis=0) / control_dt**2
    jerk = np.diff(carry, 3, axis=0) / control_dt**3
    screens = ScreenSettings()
    passes = (screening["max_tilt_deg"] <= screens.max_tilt_deg
              and screening["spill_fraction"] <= screens.max_spill_fraction
              and screening["slosh_ratio"] <= screens.max_slosh_ratio)
    return dict(file=Path(h5_path).name, success=bool(screening["success"]),
                passes_screens=bool(passes), max_tilt_deg=float(screening["max_tilt_deg"]),
                spill_fraction=float(screening["spill_fraction"]),
                slosh_ratio=float(screening["slosh_ratio"]),
                peak_accel=float(np.linalg.norm(accel, axis=1).max()) if len(accel) else 0.0,
                peak_horizontal_accel=(float(np.linalg.norm(accel[:, :2], axis=1).max())
                                       if len(accel) else 0.0),
                peak_jerk=float(np.linalg.norm(jerk, axis=1).max()) if len(jerk) else 0.0)


_MOTION_KEYS = ("max_tilt_deg", "slosh_ratio", "spill_fraction", "peak_accel",
                "peak_horizontal_accel", "peak_jerk")


def motion_summary(files: list[Path]) -> dict[str, Any] | None:
    """Median, 90th percentile and maximum of each demo's motion (``episode_motion``), the
    demos that fail the screens or the task, and how many spilled anything."""
    rows = [row for row in (episode_motion(f) for f in files if f.exists()) if row is not None]
    if not rows:
        return None
    stats = {key: dict(zip(("median", "p90", "max"),
                           (float(v) for v in np.percentile([r[key] for r in rows],
                                                            [50, 90, 100]))))
             for key in _MOTION_KEYS}
    return dict(demos=len(rows), stats=stats,
                spilled_any=sum(r["spill_fraction"] > 0 for r in rows),
                mean_spill_fraction=float(np.mean([r["spill_fraction"] for r in rows])),
                fail_screens=[r for r in rows if not r["passes_screens"]],
                fail_task=[r["file"] for r in rows if not r["success"]])


def summarize_dataset(folder: Path) -> dict[str, Any]:
    folder = Path(folder)
    log_path = folder / "log.jsonl"
    if not log_path.exists():
        raise FileNotFoundError(f"{folder} is not a demo dataset (no log.jsonl); make one with "
                                f"scripts/generate_demos.py")
    logs = sorted(JsonlLog(log_path, key=lambda r: r["index"]).load().values(),
                  key=lambda r: r["index"])
    manifest = data_home.read_manifest(folder) or {}
    counts: Counter = Counter()
    stage_seconds: Counter = Counter()
    rejections: Counter = Counter()
    for log in logs:
        counts.update(log.get("counts", {}))
        stage_seconds.update(log.get("stage_seconds", {}))
        for rejection in log.get("rejections", []):
            rejections[rejection["stage"]] += 1
    accepted = [log for log in logs if log["accepted"]]
    ended = Counter(log["stage"] for log in logs)
    files = [folder / log["file"] for log in accepted if log.get("file")]
    missing = [str(f) for f in files if not f.exists()]
    episode_bytes = sum(f.stat().st_size for f in files if f.exists())
    total_bytes = sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())
    worker_seconds = sum(log.get("seconds", 0.0) for log in logs)
    screened = counts["executions"]
    funnel = [
        ("episodes", len(logs), len(logs) - ended.get("proposal", 0) - ended.get("error", 0)),
        ("grasp proposals", counts["proposals"], counts["judge_accepted"]),
        ("planning (judged grasps tried)", counts["plans_tried"], counts["plans_found"]),
        ("tilt screen (executions)", screened, screened - rejections["tilt_screen"]),
        ("fluid screen", screened - rejections["tilt_screen"],
         screened - rejections["tilt_screen"] - rejections["fluid_screen"]),
        ("task check", screened - rejections["tilt_screen"] - rejections["fluid_screen"],
         screened - rejections["tilt_screen"] - rejections["fluid_screen"] - rejections["task"]),
        ("accepted demos", len(logs), len(accepted)),
    ]
    shapes = observation_shapes(files[0]) if files and files[0].exists() else {}
    return dict(
        folder=str(folder),
        split=manifest.get("split"),
        settings=manifest.get("settings"),
        commits=[run.get("commit") for run in
                 [*manifest.get("runs", []), *([manifest["running"]] if "running" in manifest
                                               else [])]],
        episodes=len(logs),
        demos=len(accepted),
        missing_files=missing,
        episodes_ended_at=dict(ended),
        funnel=[dict(stage=s, into=i, out=o) for s, i, o in funnel],
        demos_per_worker_hour=3600 * len(accepted) / max(worker_seconds, 1e-9),
        seconds_per_episode=worker_seconds / max(len(logs), 1),
        stage_seconds_per_episode={k: round(v / max(len(logs), 1), 3)
                                   for k, v in sorted(stage_seconds.items())},
        bytes_on_disk=total_bytes,
        megabytes_per_demo=episode_bytes / 1e6 / max(len(accepted), 1),
        observations={k: [list(shape), dtype] for k, (shape, dtype) in shapes.items()},
        motion=motion_summary(files),
    )


def format_summary(summary: dict[str, Any]) -> str:
    settings = summary.get("settings") or {}
    # Datasets made before camera_size had its name store it as image_size.
    size = settings.get("camera_size", settings.get("image_size"))
    lines = [f"dataset   {summary['folder']}",
             f"split     {summary['split']}   obs {settings.get('obs_mode')} "
             f"{size}px   filter {settings.get('filter')}   "
             f"judge {settings.get('judge')}",
             f"demos     {summary['demos']} accepted of {summary['episodes']} episodes",
             f"rate      {summary['demos_per_worker_hour']:.0f} demos per worker-hour "
             f"({summary['seconds_per_episode']:.1f} s per episode per worker)",
             f"size      {summary['bytes_on_disk'] / 1e6:.1f} MB on disk, "
             f"{summary['megabytes_per_demo']:.2f} MB per demo file",
             f"commits   {', '.join(c[:10] for c in summary['commits'] if c) or 'unknown'}"]
    if summary["missing_files"]:
        lines.append(f"MISSING   {len(summary['missing_files'])} accepted demo files")
    lines += ["", "| stage | in | out |", "|---|---|---|"]
    lines += [f"| {row['stage']} | {row['into']} | {row['out']} |" for row in summary["funnel"]]
    lines += ["", "| stage | s per episode |", "|---|---|"]
    lines += [f"| {k} | {v:.2f} |" for k, v in summary["stage_seconds_per_episode"].items()]
    motion = summary.get("motion")
    if motion:
        lines += ["", f"motion of the {motion['demos']} demos (transport: cup acceleration and "
                  f"jerk from its recorded positions)", "",
                  "| quantity | median | p90 | max |", "|---|---|---|---|"]
        for key, stat in motion["stats"].items():
            lines.append(f"| {key} | {stat['median']:.3g} | {stat['p90']:.3g} | "
                         f"{stat['max']:.3g} |")
        fails = ", ".join(f"{r['file']} ({100 * r['spill_fraction']:.1f}% spilled, "
                          f"{r['max_tilt_deg']:.1f} deg)" for r in motion["fail_screens"])
        lines += ["", f"spilled anything: {motion['spilled_any']} demos, mean spill "
                  f"{100 * motion['mean_spill_fraction']:.2f}%",
                  f"would fail the screens: {len(motion['fail_screens'])}"
                  + (f": {fails}" if fails else ""),
                  f"fail the task: {len(motion['fail_task'])}"]
    if summary["observations"]:
        lines += ["", "| observation | shape | dtype |", "|---|---|---|"]
        lines += [f"| {k} | {tuple(s)} | {d} |" for k, (s, d) in summary["observations"].items()]
    return "\n".join(lines)
