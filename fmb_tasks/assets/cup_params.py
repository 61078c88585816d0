"""Cup families and their parameters: the sampling ranges of each family, ``CupParams`` (with
its validation and cache key) and the sampler of train and out-of-distribution cups.

Lengths are metres; the cup frame and the geometry are described in ``cup_profile``.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass

import numpy as np

from fmb_tasks.assets.cup_collision import _MAX_INTRUSION, _wall_bands
from fmb_tasks.assets.cup_profile import max_outer_radius

CUP_FAMILIES: tuple[str, ...] = ("tumbler", "pint_glass", "beer_mug", "stemless_wine", "can")

# Bump whenever generated geometry changes so stale cache entries are never reused.
GEOMETRY_VERSION = 1

# Panda fingers open to 0.08 m in total; 0.038 m radius leaves ~4 mm clearance for the grasp.
MAX_OUTER_RADIUS = 0.038
# Inner radius must stay above this so the cavity can hold liquid particles and a hull.
MIN_INNER_RADIUS = 0.01
THICKNESS_RANGE = (0.001, 0.01)
HEIGHT_RANGE = (0.05, 0.2)
BELLY_RANGE = (0.0, 0.012)
HANDLE_SIZE_RANGE = (0.015, 0.05)

_DISPLAY_NAMES: dict[str, str] = {
    "tumbler": "tumbler",
    "pint_glass": "pint glass",
    "beer_mug": "beer mug",
    "stemless_wine": "stemless wine glass",
    "can": "can",
}

# Per-family sampling ranges (m). "taper" = top_radius - bottom_radius (positive: wider at top).
# The "ood" ranges strictly contain the "train" ones; ood samples are forced to have at least one
# parameter outside its train range so every ood cup is genuinely out of distribution.
Range = tuple[float, float]
CUP_PARAM_RANGES: dict[str, dict[str, dict[str, Range]]] = {
    "tumbler": {
        "train": {
            "height": (0.080, 0.100),
            "top_radius": (0.032, 0.036),
            "taper": (0.000, 0.004),
            "wall_thickness": (0.0020, 0.0030),
            "base_thickness": (0.0060, 0.0090),
        },
        "ood": {
            "height": (0.065, 0.115),
            "top_radius": (0.028, 0.038),
            "taper": (-0.002, 0.007),
            "wall_thickness": (0.0015, 0.0040),
            "base_thickness": (0.0040, 0.0100),
        },
    },
    "pint_glass": {
        "train": {
            "height": (0.130, 0.150),
            "top_radius": (0.033, 0.036),
            "taper": (0.006, 0.009),
            "wall_thickness": (0.0020, 0.0030),
            "base_thickness": (0.0050, 0.0080),
        },
        "ood": {
            "height": (0.110, 0.170),
            "top_radius": (0.030, 0.038),
            "taper": (0.004, 0.012),
            "wall_thickness": (0.0015, 0.0035),
            "base_thickness": (0.0040, 0.0100),
        },
    },
    "beer_mug": {
        "train": {
            "height": (0.100, 0.120),
            "top_radius": (0.033, 0.036),
            "taper": (-0.001, 0.001),
            "wall_thickness": (0.0040, 0.0050),
            "base_thickness": (0.0060, 0.0080),
            "handle_size": (0.025, 0.032),
        },
        "ood": {
            "height": (0.085, 0.140),
            "top_radius": (0.030, 0.038),
            "taper": (-0.003, 0.003),
            "wall_thickness": (0.0035, 0.0060),
            "base_thickness": (0.0050, 0.0100),
            "handle_size": (0.020, 0.038),
        },
    },
    "stemless_wine": {
        "train": {
            "height": (0.090, 0.110),
            "top_radius": (0.026, 0.029),
            "taper": (0.000, 0.003),
            "belly": (0.005, 0.007),
            "wall_thickness": (0.0020, 0.0025),
            "base_thickness": (0.0050, 0.0080),
        },
        "ood": {
            "height": (0.080, 0.125),
            "top_radius": (0.024, 0.031),
            "taper": (-0.002, 0.005),
            "belly": (0.003, 0.009),
            "wall_thickness": (0.0018, 0.0030),
            "base_thickness": (0.0040, 0.0090),
        },
    },
    "can": {
        "train": {
            "height": (0.110, 0.125),
            "top_radius": (0.028, 0.030),
            "taper": (-0.005, -0.003),
            "wall_thickness": (0.0012, 0.0018),
            "base_thickness": (0.0020, 0.0040),
        },
        "ood": {
            "height": (0.095, 0.160),
            "top_radius": (0.024, 0.032),
            "taper": (-0.007, -0.001),
            "wall_thickness": (0.0010, 0.0020),
            "base_thickness": (0.0015, 0.0050),
        },
    },
}
CUP_DISTRIBUTIONS: tuple[str, ...] = ("train", "ood")


def _check_family(family: str) -> None:
    if family not in CUP_FAMILIES:
        raise ValueError(
            f"unknown cup family {family!r}; valid families: {', '.join(CUP_FAMILIES)}"
        )


@dataclass(frozen=True)
class CupParams:
    """Shape parameters of one revolved cup (SI units, see module docstring for the frame)."""

    family: str
    height: float  # outer height, m
    top_radius: float  # outer radius at the rim, m
    bottom_radius: float  # outer radius at the base, m (taper = top vs bottom)
    wall_thickness: float  # m (radial)
    base_thickness: float  # m
    belly: float = 0.0  # extra outer radius at mid-height (stemless wine glass), m
    handle: bool = False  # beer mug handle
    handle_size: float = 0.0  # handle outer reach from the wall, m

    def validate(self) -> None:
        """Raise ValueError (naming the valid range) if the cup is not buildable/graspable."""
        _check_family(self.family)
        for name in ("height", "top_radius", "bottom_radius", "wall_thickness",
                     "base_thickness", "belly", "handle_size"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
        lo, hi = HEIGHT_RANGE
        if not lo <= self.height <= hi:
            raise ValueError(f"height {self.height} m outside valid range [{lo}, {hi}] m")
        lo, hi = THICKNESS_RANGE
        for name in ("wall_thickness", "base_thickness"):
            value = getattr(self, name)
            if not lo <= value <= hi:
                raise ValueError(f"{name} {value} m outside valid range [{lo}, {hi}] m")
        min_outer = self.wall_thickness + MIN_INNER_RADIUS
        for name in ("top_radius", "bottom_radius"):
            value = getattr(self, name)
            if not min_outer < value <= MAX_OUTER_RADIUS:
                raise ValueError(
                    f"{name} {value} m outside valid range (wall_thickness + {MIN_INNER_RADIUS}"
                    f" = {min_outer:.4f}, {MAX_OUTER_RADIUS}] m (Panda gripper opens to 0.08 m)"
                )
        lo, hi = BELLY_RANGE
        if not lo <= self.belly <= hi:
            raise ValueError(f"belly {self.belly} m outside valid range [{lo}, {hi}] m")
        if self.belly > 0.0 and self.family != "stemless_wine":
            raise ValueError(f"belly > 0 is only valid for family 'stemless_wine', not "
                             f"{self.family!r}")
        if self.handle and self.family != "beer_mug":
            raise ValueError(f"handle=True is only valid for family 'beer_mug', not "
                             f"{self.family!r}")
        if self.handle:
            lo, hi = HANDLE_SIZE_RANGE
            if not lo <= self.handle_size <= hi:
                raise ValueError(f"handle_size {self.handle_size} m outside valid range "
                                 f"[{lo}, {hi}] m")
        elif self.handle_size != 0.0:
            raise ValueError("handle_size must be 0.0 when handle=False")
        if self.family == "can" and self.top_radius > self.bottom_radius:
            raise ValueError("a can's neck narrows: top_radius must be <= bottom_radius")
        max_r = max_outer_radius(self)
        if max_r > MAX_OUTER_RADIUS + 1e-12:
            raise ValueError(f"maximum outer radius {max_r:.4f} m (with belly) exceeds "
                             f"{MAX_OUTER_RADIUS} m (Panda gripper opens to 0.08 m)")
        intrusion = max(band.intrusion for band in _wall_bands(self))
        if intrusion > _MAX_INTRUSION:
            raise ValueError(
                f"belly {self.belly} m is too strong for height {self.height} m and wall "
                f"{self.wall_thickness} m: convex collision would protrude {intrusion * 1e3:.2f}"
                f" mm into the cavity (limit {_MAX_INTRUSION * 1e3:.1f} mm)"
            )

    def key(self) -> str:
        """Stable short hash of the parameters (and geometry version) for caching."""
        payload = {k: (round(v, 9) if isinstance(v, float) else v) for k, v in asdict(self).items()}
        payload["_version"] = GEOMETRY_VERSION
        blob = json.dumps(payload, sort_keys=True).encode()
        return hashlib.sha1(blob).hexdigest()[:12]

    def display_name(self) -> str:
        """Human name used in language instructions, e.g. "stemless wine glass"."""
        _check_family(self.family)
        return _DISPLAY_NAMES[self.family]


def sample_cup_params(family: str, rng: np.random.Generator,
                      distribution: str = "train") -> CupParams:
    """Draw a valid cup of ``family`` from the "train" or "ood" parameter ranges.

    "ood" draws every parameter from its wider ood range and then guarantees that at least one
    parameter lies outside its train range (re-drawing one from the outside part if needed).
    """
    _check_family(family)
    if distribution not in CUP_DISTRIBUTIONS:
        raise ValueError(f"unknown distribution {distribution!r}; valid distributions: "
                         f"{', '.join(CUP_DISTRIBUTIONS)}")
    ranges = CUP_PARAM_RANGES[family][distribution]
    train = CUP_PARAM_RANGES[family]["train"]
    for _ in range(1000):
        values = {name: float(rng.uniform(lo, hi)) for name, (lo, hi) in ranges.items()}
        if distribution == "ood" and not any(_outside(values[n], train[n]) for n in values):
            name = list(ranges)[int(rng.integers(len(ranges)))]
            values[name] = _sample_outside(rng, ranges[name], train[name])
        params = CupParams(
            family=family,
            height=values["height"],
            top_radius=values["top_radius"],
            bottom_radius=values["top_radius"] - values["taper"],
            wall_thickness=values["wall_thickness"],
            base_thickness=values["base_thickness"],
            belly=values.get("belly", 0.0),
            handle="handle_size" in values,
            handle_size=values.get("handle_size", 0.0),
        )
        try:
            params.validate()
        except ValueError:
            continue  # e.g. wide rim + negative taper exceeds the gripper limit: redraw
        return params
    raise RuntimeError(f"could not sample a valid {family} cup from {distribution} ranges")


def _outside(value: float, rng_train: Range) -> bool:
    return value < rng_train[0] or value > rng_train[1]


def _sample_outside(rng: np.random.Generator, wide: Range, narrow: Range) -> float:
    """Uniform sample from wide minus narrow (both ood ranges strictly contain train ranges)."""
    below = max(0.0, narrow[0] - wide[0])
    above = max(0.0, wide[1] - narrow[1])
    u = float(rng.uniform(0.0, below + above))
    return wide[0] + u if u < below else narrow[1] + (u - below)
