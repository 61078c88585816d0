"""What a demo dataset folder holds, read from its log, manifest and episode files."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

from fmb_tasks import data_home
from fmb_tasks.datagen.recording import observation_shapes
from fmb_tasks.jobs import JsonlLog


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
    if summary["observations"]:
        lines += ["", "| observation | shape | dtype |", "|---|---|---|"]
        lines += [f"| {k} | {tuple(s)} | {d} |" for k, (s, d) in summary["observations"].items()]
    return "\n".join(lines)
