"""Procedural table and background textures (no downloads), cached as PNG files.

Each named texture is a deterministic function of its name, drawn with numpy and OpenCV, so a
fresh machine rebuilds exactly the same images.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from fmb_tasks.assets.cache import asset_cache_dir

TEXTURE_SIZE = 512


def _smooth_noise(rng: np.random.Generator, size: int, scale: int) -> np.ndarray:
    """Value noise in [0, 1]: a coarse random grid upsampled with cubic interpolation."""
    coarse = rng.random((max(2, size // scale), max(2, size // scale))).astype(np.float32)
    return cv2.resize(coarse, (size, size), interpolation=cv2.INTER_CUBIC).clip(0.0, 1.0)


def _wood(base: tuple[int, int, int], dark: tuple[int, int, int], seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    size = TEXTURE_SIZE
    y, x = np.mgrid[0:size, 0:size].astype(np.float32) / size
    warp = _smooth_noise(rng, size, 64) * 3.0
    rings = 0.5 + 0.5 * np.sin((x * 18.0 + warp) * np.pi)
    grain = _smooth_noise(rng, size, 4) * 0.25
    t = np.clip(rings * 0.75 + grain, 0.0, 1.0)[..., None]
    image = np.asarray(base, np.float32) * (1 - t) + np.asarray(dark, np.float32) * t
    return image.astype(np.uint8)


def _stone(base: tuple[int, int, int], vein: tuple[int, int, int], seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    size = TEXTURE_SIZE
    turbulence = sum(_smooth_noise(rng, size, s) / (i + 1) for i, s in enumerate((128, 32, 8)))
    veins = np.abs(np.sin(turbulence * 9.0))[..., None] ** 0.3
    image = np.asarray(vein, np.float32) * (1 - veins) + np.asarray(base, np.float32) * veins
    return image.astype(np.uint8)


def _checker(a: tuple[int, int, int], b: tuple[int, int, int], cells: int) -> np.ndarray:
    size = TEXTURE_SIZE
    y, x = np.mgrid[0:size, 0:size] * cells // size
    mask = ((x + y) % 2 == 0)[..., None]
    return np.where(mask, np.asarray(a, np.uint8), np.asarray(b, np.uint8))


def _bricks(mortar: tuple[int, int, int], brick: tuple[int, int, int], seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    size = TEXTURE_SIZE
    image = np.empty((size, size, 3), np.uint8)
    image[:] = mortar
    rows, cols = 16, 8
    h, w = size // rows, size // cols
    for r in range(rows):
        offset = (w // 2) * (r % 2)
        for c in range(-1, cols + 1):
            x0 = c * w + offset + 3
            shade = rng.uniform(0.8, 1.15)
            colour = tuple(int(min(255, v * shade)) for v in brick)
            cv2.rectangle(image, (x0, r * h + 3), (x0 + w - 6, r * h + h - 3), colour, -1)
    return image


def _flat_noise(colour: tuple[int, int, int], seed: int, amount: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    noise = (_smooth_noise(rng, TEXTURE_SIZE, 16) - 0.5) * amount
    return np.clip(np.asarray(colour, np.float32) * (1 + noise[..., None]), 0, 255).astype(np.uint8)


# RGB images (OpenCV writes BGR, we convert at save time).
TEXTURES: dict[str, Callable[[], np.ndarray]] = {
    # training table tops
    "oak": lambda: _wood((196, 150, 98), (150, 100, 58), 1),
    "walnut": lambda: _wood((110, 72, 45), (70, 42, 26), 2),
    "slate": lambda: _stone((70, 74, 80), (45, 48, 52), 3),
    # held-out table tops
    "marble": lambda: _stone((235, 232, 228), (120, 120, 125), 4),
    "checker": lambda: _checker((225, 225, 225), (40, 40, 40), 16),
    # backgrounds (floor and backdrop)
    "studio_grey": lambda: _flat_noise((128, 128, 130), 5, 0.15),
    "brick_red": lambda: _bricks((190, 185, 175), (150, 60, 45), 6),
    "night_navy": lambda: _flat_noise((30, 40, 80), 7, 0.3),
}


def texture_path(name: str, cache_dir: Path | None = None) -> Path:
    """Path of the PNG for ``name``, generating it on first use."""
    if name not in TEXTURES:
        raise ValueError(f"unknown texture {name!r}; valid textures: {', '.join(TEXTURES)}")
    directory = Path(cache_dir) if cache_dir is not None else asset_cache_dir("textures")
    path = directory / f"{name}.png"
    if not path.exists():
        directory.mkdir(parents=True, exist_ok=True)
        # Write to a per-process temporary name, then rename: parallel workers never see a
        # half-written file.
        tmp = directory / f".{name}.{os.getpid()}.png"
        cv2.imwrite(str(tmp), cv2.cvtColor(TEXTURES[name](), cv2.COLOR_RGB2BGR))
        os.replace(tmp, path)
    return path


def tiled_plane_path(name: str, half_x: float, half_y: float, tile: float = 0.4,
                     cache_dir: Path | None = None) -> Path:
    """An OBJ quad (z = 0, normal +z) of ``2 half_x x 2 half_y`` m showing ``name`` tiled every
    ``tile`` m. A box's own UVs stretch one image over a whole face, which blurs wood grain
    over a 1.2 m table top."""
    image = texture_path(name, cache_dir)
    directory = image.parent
    stem = f"plane-{name}-{half_x:.3f}-{half_y:.3f}-{tile:.3f}"
    obj = directory / f"{stem}.obj"
    if not obj.exists():
        ru, rv = 2 * half_x / tile, 2 * half_y / tile
        (directory / f"{stem}.mtl").write_text(
            f"newmtl surface\nKd 1 1 1\nKs 0 0 0\nmap_Kd {image.name}\n")
        text = (f"mtllib {stem}.mtl\n"
                f"v {-half_x} {-half_y} 0\nv {half_x} {-half_y} 0\n"
                f"v {half_x} {half_y} 0\nv {-half_x} {half_y} 0\n"
                f"vt 0 0\nvt {ru} 0\nvt {ru} {rv}\nvt 0 {rv}\nvn 0 0 1\n"
                "usemtl surface\nf 1/1/1 2/2/1 3/3/1\nf 1/1/1 3/3/1 4/4/1\n")
        tmp = directory / f".{stem}.{os.getpid()}.obj"
        tmp.write_text(text)
        os.replace(tmp, obj)
    return obj
