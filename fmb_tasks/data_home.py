"""Where FMB keeps datasets, and what each one records about how it was made.

``$FMB_DATA_DIR`` (default ``~/.cache/fmb/data``) holds datasets outside any checkout. Each
dataset folder has a ``manifest.json``: its kind, split, settings, counts and the code commits
that wrote it (one entry per generation run, so a resumed dataset lists every commit).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from pathlib import Path
from typing import Any

MANIFEST = "manifest.json"
MANIFEST_VERSION = 1
_REPO_ROOT = Path(__file__).resolve().parents[1]


def data_dir() -> Path:
    """``$FMB_DATA_DIR``, else ``~/.cache/fmb/data``."""
    root = os.environ.get("FMB_DATA_DIR")
    return Path(root).expanduser() if root else Path.home() / ".cache" / "fmb" / "data"


def code_commit() -> dict[str, Any]:
    """The checkout's commit and whether it had uncommitted changes (None outside git)."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=_REPO_ROOT, capture_output=True,
                              text=True, timeout=10, check=True).stdout.strip()
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                                cwd=_REPO_ROOT, capture_output=True, text=True, timeout=10,
                                check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": head, "dirty": bool(status)}


def check_writable(folder: Path, min_free_bytes: int) -> None:
    """Create ``folder`` and make sure a file can be written there and enough space is free;
    one clear error otherwise."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / ".write-test"
        probe.write_bytes(b"ok")
        probe.unlink()
    except OSError as error:
        raise OSError(f"cannot write to the data folder {folder}: {error.strerror or error}; "
                      f"choose another with --out or $FMB_DATA_DIR") from None
    free = shutil.disk_usage(folder).free
    if free < min_free_bytes:
        raise OSError(f"only {free / 1e6:.0f} MB free under {folder}, this run needs about "
                      f"{min_free_bytes / 1e6:.0f} MB; free space or choose another --out")


def read_manifest(folder: Path) -> dict[str, Any] | None:
    path = Path(folder) / MANIFEST
    return json.loads(path.read_text()) if path.exists() else None


def write_manifest(folder: Path, kind: str, split: str, settings: dict[str, Any],
                   counts: dict[str, Any], extra: dict[str, Any] | None = None,
                   finished_run: bool = True) -> dict[str, Any]:
    """Write ``folder/manifest.json``; ``finished_run`` adds this run's commit to the history
    (a run writes the manifest once when it starts, so that a killed run's folder has one)."""
    previous = read_manifest(folder) or {}
    runs = list(previous.get("runs", []))
    now = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    if finished_run:
        runs.append({"finished": now, **code_commit()})
    extra = {k: v for k, v in previous.items() if k == "observations"} | (extra or {})
    manifest = {"manifest_version": MANIFEST_VERSION, "kind": kind, "split": split,
                "settings": settings, "counts": counts, **extra, "runs": runs}
    if not finished_run:
        manifest["running"] = {"started": now, **code_commit()}
    tmp = Path(folder) / (MANIFEST + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=2))
    os.replace(tmp, Path(folder) / MANIFEST)
    return manifest
