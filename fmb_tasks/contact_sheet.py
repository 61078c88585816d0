"""Frames of failed evaluation trials: a strip of snapshots per trial, and a contact sheet
that stacks the strips with what went wrong, so a failure mode can be seen at a glance.

The evaluation renders the human camera at a few evenly spaced steps of every trial (cheap
against the episode) and keeps the strip of a failed one as a PNG beside its log;
``scripts/failure_report.py --contact-sheet`` lays them out."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

THUMBNAIL_SIZE = 160  # px per frame in a strip
LABEL_HEIGHT = 22  # px of text above each strip


def snapshot_steps(max_steps: int, count: int) -> tuple[int, ...]:
    """``count`` control steps spread evenly over an episode, the first and the last included."""
    if count < 1:
        return ()
    if count == 1:
        return (max_steps - 1,)
    return tuple(int(round(i * (max_steps - 1) / (count - 1))) for i in range(count))


def thumbnail(image: Any) -> np.ndarray:
    """One (H, W, 3) uint8 render (a batched tensor from ``env.render()`` is fine) shrunk to
    ``THUMBNAIL_SIZE`` px wide."""
    array = np.asarray(image.cpu() if hasattr(image, "cpu") else image)
    while array.ndim > 3:
        array = array[0]
    scale = THUMBNAIL_SIZE / array.shape[1]
    size = (THUMBNAIL_SIZE, max(1, int(round(array.shape[0] * scale))))
    return cv2.resize(array.astype(np.uint8), size, interpolation=cv2.INTER_AREA)


def write_strip(frames: Sequence[np.ndarray], path: Path) -> Path:
    """The frames side by side as one RGB PNG."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    strip = np.concatenate(list(frames), axis=1)
    if not cv2.imwrite(str(path), cv2.cvtColor(strip, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {path}")
    return path


def _label(width: int, text: str) -> np.ndarray:
    bar = np.full((LABEL_HEIGHT, width, 3), 255, np.uint8)
    cv2.putText(bar, text, (4, LABEL_HEIGHT - 7), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1,
                cv2.LINE_AA)
    return bar


def contact_sheet(entries: Sequence[tuple[str, Path]]) -> np.ndarray:
    """(label, strip PNG) pairs -> one RGB image, a labelled strip per row."""
    if not entries:
        raise ValueError("no frame strips to lay out (the evaluation keeps strips of failed "
                         "trials only; rerun it with failure frames on)")
    rows = []
    for text, path in entries:
        strip = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if strip is None:
            raise FileNotFoundError(f"frame strip {path} is missing or unreadable")
        strip = cv2.cvtColor(strip, cv2.COLOR_BGR2RGB)
        rows.append((text, strip))
    width = max(strip.shape[1] for _, strip in rows)
    sheet = []
    for text, strip in rows:
        pad = np.full((strip.shape[0], width - strip.shape[1], 3), 255, np.uint8)
        sheet += [_label(width, text), np.concatenate([strip, pad], axis=1)]
    return np.concatenate(sheet, axis=0)


def save_image(image: np.ndarray, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {path}")
    return path
