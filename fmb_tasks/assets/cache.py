"""The on-disk asset cache shared by the procedural cups and the render-light robot.

Entries live under ``$FMB_ASSET_DIR/<kind>`` (default ``~/.cache/fmb/<kind>``). A new entry is
written into a temporary folder beside it and renamed into place, so concurrent processes (an
evaluation's workers) never see half-written files.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path


def asset_cache_dir(kind: str) -> Path:
    root = os.environ.get("FMB_ASSET_DIR")
    return Path(root) / kind if root else Path.home() / ".cache" / "fmb" / kind


def build_atomically(final: Path, write: Callable[[Path], None],
                     is_complete: Callable[[Path], bool]) -> None:
    """Make ``final`` a complete entry: unless ``is_complete(final)``, call ``write`` on a fresh
    temporary folder and rename it into place. A broken entry in the way is moved aside
    (renames are atomic); if another process wins the race, its entry is kept."""
    if is_complete(final):
        return
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{final.name}-", dir=final.parent))
    try:
        write(tmp)
        try:
            os.rename(tmp, final)
        except OSError:
            if not is_complete(final):
                trash = Path(tempfile.mkdtemp(prefix=f".trash-{final.name}-", dir=final.parent))
                try:
                    os.rename(final, trash / "old")
                except OSError:
                    pass  # someone else moved it already
                shutil.rmtree(trash, ignore_errors=True)
                try:
                    os.rename(tmp, final)
                except OSError:
                    pass  # a concurrent builder won the race
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if not is_complete(final):
        raise RuntimeError(f"failed to build the asset cache entry {final}")
