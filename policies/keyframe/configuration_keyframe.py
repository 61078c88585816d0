"""Configuration of the keyframe (RVT-2-style) policy: one dataclass, named presets.

``paper`` follows RVT-2's recipe where it carries over (224 px virtual views with 14 px
patches, a 512-wide 8-layer multi-view transformer, two stages with the second zoomed in,
5 deg rotation bins, translation and yaw augmentation); it optimises with AdamW, warm-up and
cosine decay because torch has no LAMB optimiser (RVT's choice). ``cpu`` is the same code
path shrunk so that a training step takes about a second on two CPU cores.
Lengths are in metres, angles in degrees.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import ClassVar

from fmb_tasks.envs.scene_builder import ROBOT_BASE_POSE
from fmb_tasks.language import MAX_TOKENS, vocabulary

# The three orthographic virtual views RVT-2 renders (see ``render.VIEWS``).
VIEW_NAMES: tuple[str, ...] = ("top", "front", "side")
ROTATION_HEADS: tuple[str, ...] = ("rot6d", "bins")


@dataclass(frozen=True)
class KeyframeConfig:
    name: str = "paper"

    # --- inputs ------------------------------------------------------------------------
    cameras: tuple[str, ...] = ("front_camera", "hand_camera")
    # Workspace box in the robot base frame (base at world (-0.615, 0, 0), axes as world):
    # covers every cup region, platform and keyframe of the splits with margin for the
    # translation augmentation, plus the table top so the views show the support surface.
    workspace_min: tuple[float, float, float] = (0.20, -0.40, -0.03)
    workspace_max: tuple[float, float, float] = (1.00, 0.40, 0.45)
    max_depth: float = 2.0  # m; farther camera pixels are background (floor, backdrop)
    # Robot base pose in the world (pos, wxyz): not part of the observation, constant in FMB.
    base_pos: tuple[float, float, float] = field(
        default_factory=lambda: tuple(float(x) for x in ROBOT_BASE_POSE.p))
    base_quat: tuple[float, float, float, float] = field(
        default_factory=lambda: tuple(float(x) for x in ROBOT_BASE_POSE.q))
    vocab_size: int = field(default_factory=lambda: len(vocabulary()))
    max_tokens: int = MAX_TOKENS

    # --- virtual views ---------------------------------------------------------------
    views: tuple[str, ...] = ("top", "front", "side")
    view_size: int = 224  # each virtual view and its heatmap, px square
    # Stage two re-renders a cube of this half edge around the coarse estimate (RVT-2 zooms
    # in about 4x on the coarse stage's box).
    fine_half_extent: float = 0.10
    # Training centres stage two on the target plus uniform noise of this size (m), as RVT-2
    # does, so that it learns to correct coarse errors instead of always seeing the target
    # in the middle of its views.
    fine_center_noise: float = 0.03

    # --- network -----------------------------------------------------------------------
    patch_size: int = 14
    dim: int = 512
    heads: int = 8
    layers_per_view: int = 4  # attention within each view (and the language) first
    layers_joint: int = 4  # then across all views and the language
    mlp_ratio: float = 4.0
    dropout: float = 0.1
    decoder_channels: int = 64
    head_hidden: int = 512

    # --- outputs -----------------------------------------------------------------------
    # "bins": RVT-2's three euler angles in rotation_bin_deg bins (relative to a side grasp,
    # see rotation.py); "rot6d": a regressed 6D rotation (first two matrix columns, Gram-
    # Schmidt on the way back), continuous over all of SO(3). The planner's demos hold side,
    # oblique and top-down grasps, and the side-grasp euler chart is singular at top-down
    # ones. On the 20-demo set (cpu preset) rot6d fitted the training keyframes to 12.8 deg
    # in 40 epochs, the bins to 21.2 deg in 60; on held-out demos both were ~150 deg off the
    # demo's own grasp, which for a round cup is one of many valid grasps (README).
    rotation_head: str = "rot6d"
    rotation_bin_deg: float = 5.0
    heatmap_sigma_px: float = 1.5  # Gaussian target heatmap width, pixels

    # --- data and augmentation ------------------------------------------------------------
    grasp_sample_steps: tuple[int, ...] = (0, 2, 4, 6)  # episode steps -> grasp keyframe
    place_sample_offsets: tuple[int, ...] = (2, 5, 8, 11)  # grasp step + k -> place keyframe
    aug_translation: tuple[float, float, float] = (0.10, 0.10, 0.05)  # m, uniform +-
    aug_yaw_deg: float = 30.0  # uniform +-, about a vertical axis through the workspace centre

    # --- optimisation ----------------------------------------------------------------------
    batch_size: int = 24
    lr: float = 1e-4
    weight_decay: float = 1e-4
    warmup_steps: int = 2000
    epochs: int = 100
    grad_clip: float = 1.0

    # Old field name -> new, for configs saved before a rename (``from_dict``).
    RENAMED_FIELDS: ClassVar[dict[str, str]] = {"image_size": "view_size"}

    def __post_init__(self) -> None:
        unknown = [v for v in self.views if v not in VIEW_NAMES]
        if unknown or not self.views:
            raise ValueError(f"unknown views {unknown}; valid views: {', '.join(VIEW_NAMES)}")
        if self.view_size % self.patch_size:
            raise ValueError(f"view_size {self.view_size} must be a multiple of patch_size "
                             f"{self.patch_size}")
        if self.dim % self.heads:
            raise ValueError(f"dim {self.dim} must be divisible by heads {self.heads}")
        if self.rotation_head not in ROTATION_HEADS:
            raise ValueError(f"unknown rotation_head {self.rotation_head!r}; valid: "
                             f"{', '.join(ROTATION_HEADS)}")
        if 360.0 % self.rotation_bin_deg:
            raise ValueError(f"rotation_bin_deg {self.rotation_bin_deg} must divide 360")
        if any(lo >= hi for lo, hi in zip(self.workspace_min, self.workspace_max)):
            raise ValueError(f"empty workspace box {self.workspace_min} .. {self.workspace_max}")
        if not self.cameras:
            raise ValueError("at least one camera is needed")

    @property
    def num_rotation_bins(self) -> int:
        return int(round(360.0 / self.rotation_bin_deg))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> KeyframeConfig:
        data = {cls.RENAMED_FIELDS.get(k, k): v for k, v in data.items()}
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"unknown keyframe config fields {unknown}; valid: {sorted(names)}")
        # JSON / torch.save round trips turn tuples into lists; the dataclass is frozen and
        # hashable only with tuples.
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})

    def replace(self, **changes) -> KeyframeConfig:
        return dataclasses.replace(self, **changes)


def _paper() -> KeyframeConfig:
    return KeyframeConfig(name="paper")


def _cpu() -> KeyframeConfig:
    # Same architecture, shrunk: 32 px views, 4x4 patches, a 64-wide two+two layer
    # transformer. Translation resolution is still ~2.5 cm (coarse) and ~0.6 cm (fine) per
    # pixel because the second stage zooms in.
    return KeyframeConfig(
        name="cpu", view_size=32, patch_size=4, dim=64, heads=4, layers_per_view=1,
        layers_joint=2, dropout=0.0, decoder_channels=16, head_hidden=64, batch_size=4,
        lr=3e-4, warmup_steps=10, epochs=20, fine_half_extent=0.10)


PRESETS = {"paper": _paper, "cpu": _cpu}


def get_config(name: str) -> KeyframeConfig:
    """The preset ``name`` (``paper`` or ``cpu``)."""
    if name not in PRESETS:
        raise ValueError(f"unknown keyframe config {name!r}; valid configs: {', '.join(PRESETS)}")
    return PRESETS[name]()
