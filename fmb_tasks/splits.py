"""Dataset and evaluation splits: scene variations, cup instances and fixed episode configs.

The paper trains on 12 scene variations (100 demos each) and evaluates 50 fixed configurations in
each of four splits. We reproduce that structure procedurally:

* ``train``: the 12 named scene variations (3 table textures x 2 lightings x 2 platform
  layouts, one studio background) with the 20 training cup instances. Config index ``i`` uses
  scene variation ``i % 12``, so indices 0..1199 give 100 episodes per variation.
* ``in_domain``: the same distributions as ``train`` with disjoint random streams.
* ``ood_object``: held-out cup instances (10, drawn from wider parameter ranges, so some shapes
  lie outside anything seen in training) in training scenes.
* ``ood_scene``: training cups in held-out table textures, lightings and backgrounds.
* ``ood_object_scene``: both shifts.

Every evaluation split has exactly ``NUM_EVAL_CONFIGS`` (50) configurations. A config is a pure
function of ``(split, index)``, so every method is evaluated on the same initial states.
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass
from functools import cache, lru_cache

import numpy as np

from fmb_tasks.assets.cups import CUP_FAMILIES, CupParams, sample_cup_params

SPLITS: tuple[str, ...] = ("train", "in_domain", "ood_object", "ood_scene", "ood_object_scene")
EVAL_SPLITS: tuple[str, ...] = SPLITS[1:]
NUM_EVAL_CONFIGS = 50
NUM_TRAIN_CONFIGS = 1200

TRAIN_TABLE_TEXTURES: tuple[str, ...] = ("oak", "walnut", "slate")
OOD_TABLE_TEXTURES: tuple[str, ...] = ("marble", "checker")
TRAIN_LIGHTINGS: tuple[str, ...] = ("daylight", "warm_lamp")
OOD_LIGHTINGS: tuple[str, ...] = ("dim_blue", "low_side")
TRAIN_BACKGROUNDS: tuple[str, ...] = ("studio_grey",)
OOD_BACKGROUNDS: tuple[str, ...] = ("brick_red", "night_navy")
PLATFORM_LAYOUTS: tuple[str, ...] = ("left", "front")

# Named colours (linear RGB) so the instruction can say which platform to use.
PLATFORM_COLOURS: dict[str, tuple[float, float, float]] = {
    "blue": (0.10, 0.25, 0.80),
    "red": (0.80, 0.12, 0.10),
    "green": (0.12, 0.60, 0.18),
    "yellow": (0.90, 0.75, 0.10),
    "white": (0.85, 0.85, 0.85),
}

TRAIN_CUPS_PER_FAMILY = 4
OOD_CUPS_PER_FAMILY = 2

# Fill level as a fraction of the cavity depth, drawn per episode: deep enough that careless
# motion spills, shallow enough that careful motion need not.
FILL_FRACTION_RANGE = (0.5, 0.7)
PLATFORM_HEIGHT_RANGE = (0.04, 0.12)  # m, platform top above the table
PLATFORM_HALF_SIZE_RANGE = (0.06, 0.085)  # m, half edge of the square top

# World-frame regions (table top at z=0, robot base at x=-0.615) for cup and platform centres,
# chosen so that both stay inside the Panda's comfortable reach with a side grasp.
_LAYOUT_REGIONS: dict[str, dict[str, tuple[tuple[float, float], tuple[float, float]]]] = {
    "left": {"cup": ((-0.10, 0.00), (-0.22, -0.12)), "platform": ((-0.06, 0.06), (0.14, 0.22))},
    "front": {"cup": ((-0.20, -0.10), (-0.20, -0.10)), "platform": ((0.04, 0.12), (-0.04, 0.08))},
}

_SPLIT_STREAM = {split: int(hashlib.sha256(split.encode()).hexdigest()[:8], 16) for split in SPLITS}

INSTRUCTION_TEMPLATES: tuple[str, ...] = (
    "carry the {cup} to the {colour} platform without spilling",
    "move the {cup} onto the {colour} platform without spilling",
    "put the {cup} on the {colour} platform and do not spill",
    "place the {cup} on the {colour} platform carefully",
)


@dataclass(frozen=True)
class SceneVariation:
    """The look of the scene: what ``ood_scene`` changes."""

    table_texture: str
    lighting: str
    background: str
    platform_layout: str

    @property
    def name(self) -> str:
        return f"{self.table_texture}-{self.lighting}-{self.background}-{self.platform_layout}"


@dataclass(frozen=True)
class EpisodeConfig:
    """Everything that defines an episode's initial state except the robot's joint noise."""

    split: str
    index: int
    scene: SceneVariation
    cup: CupParams
    cup_instance: str
    cup_xy: tuple[float, float]
    cup_yaw: float
    platform_center_xy: tuple[float, float]
    platform_half_size: float
    platform_height: float
    platform_colour: str
    fill_fraction: float
    instruction: str

    def geometry_key(self) -> tuple:
        """What needs a scene rebuild (reconfiguration) when it changes."""
        return (self.scene.table_texture, self.scene.background, self.scene.lighting,
                self.cup, self.platform_half_size, self.platform_height, self.platform_colour)

    def to_json(self) -> dict:
        data = dataclasses.asdict(self)
        data["scene"]["name"] = self.scene.name
        return data


def instruction_one_hot(config: EpisodeConfig) -> np.ndarray:
    """(len(CUP_FAMILIES) + len(PLATFORM_COLOURS),) float32: the instruction's cup family and
    platform colour, one-hot each (the ``instruction_one_hot`` observation)."""
    code = np.zeros(len(CUP_FAMILIES) + len(PLATFORM_COLOURS), np.float32)
    code[CUP_FAMILIES.index(config.cup.family)] = 1.0
    code[len(CUP_FAMILIES) + list(PLATFORM_COLOURS).index(config.platform_colour)] = 1.0
    return code


def train_scene_variations() -> tuple[SceneVariation, ...]:
    """The 12 named training scene variations, in a fixed order."""
    return tuple(
        SceneVariation(texture, lighting, TRAIN_BACKGROUNDS[0], layout)
        for texture in TRAIN_TABLE_TEXTURES
        for lighting in TRAIN_LIGHTINGS
        for layout in PLATFORM_LAYOUTS
    )


def ood_scene_variations() -> tuple[SceneVariation, ...]:
    return tuple(
        SceneVariation(texture, lighting, background, layout)
        for texture in OOD_TABLE_TEXTURES
        for lighting in OOD_LIGHTINGS
        for background in OOD_BACKGROUNDS
        for layout in PLATFORM_LAYOUTS
    )


@cache
def cup_instances(distribution: str) -> tuple[tuple[str, CupParams], ...]:
    """Named cup instances: ``train`` (seen in training) or ``ood`` (held out)."""
    if distribution == "train":
        per_family, stream = TRAIN_CUPS_PER_FAMILY, 11
    elif distribution == "ood":
        per_family, stream = OOD_CUPS_PER_FAMILY, 23
    else:
        raise ValueError(f"unknown cup distribution {distribution!r}; valid: 'train', 'ood'")
    instances = []
    for family_index, family in enumerate(CUP_FAMILIES):
        for k in range(per_family):
            rng = np.random.default_rng([stream, family_index, k])
            instances.append((f"{distribution}/{family}/{k}",
                              sample_cup_params(family, rng, distribution)))
    return tuple(instances)


def num_configs(split: str) -> int:
    check_split(split)
    return NUM_TRAIN_CONFIGS if split == "train" else NUM_EVAL_CONFIGS


def check_split(split: str) -> None:
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; valid splits: {', '.join(SPLITS)}")


def _uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return float(rng.uniform(bounds[0], bounds[1]))


@lru_cache(maxsize=4096)
def episode_config(split: str, index: int) -> EpisodeConfig:
    """The deterministic episode configuration ``index`` of ``split``."""
    check_split(split)
    count = num_configs(split)
    if not 0 <= int(index) < count:
        raise ValueError(f"config index {index} out of range for split {split!r}: "
                         f"valid indices are 0..{count - 1}")
    index = int(index)
    rng = np.random.default_rng([_SPLIT_STREAM[split], index])

    if split == "train":
        scene = train_scene_variations()[index % 12]
    elif split in ("in_domain", "ood_object"):
        scene = train_scene_variations()[int(rng.integers(12))]
    else:
        variations = ood_scene_variations()
        scene = variations[int(rng.integers(len(variations)))]

    cups = cup_instances("ood" if split in ("ood_object", "ood_object_scene") else "train")
    cup_instance, cup = cups[int(rng.integers(len(cups)))]

    regions = _LAYOUT_REGIONS[scene.platform_layout]
    cup_xy = (_uniform(rng, regions["cup"][0]), _uniform(rng, regions["cup"][1]))
    platform_xy = (_uniform(rng, regions["platform"][0]), _uniform(rng, regions["platform"][1]))
    if cup.handle:
        # Handle turned away from the robot (+x) within +-60 deg, so a side grasp from the
        # robot's side is possible; the handle's direction still varies.
        cup_yaw = _uniform(rng, (-np.pi / 3, np.pi / 3))
    else:
        cup_yaw = _uniform(rng, (-np.pi, np.pi))
    colour = list(PLATFORM_COLOURS)[int(rng.integers(len(PLATFORM_COLOURS)))]
    template = INSTRUCTION_TEMPLATES[int(rng.integers(len(INSTRUCTION_TEMPLATES)))]
    return EpisodeConfig(
        split=split,
        index=index,
        scene=scene,
        cup=cup,
        cup_instance=cup_instance,
        cup_xy=cup_xy,
        cup_yaw=cup_yaw,
        platform_center_xy=platform_xy,
        platform_half_size=_uniform(rng, PLATFORM_HALF_SIZE_RANGE),
        platform_height=_uniform(rng, PLATFORM_HEIGHT_RANGE),
        platform_colour=colour,
        fill_fraction=_uniform(rng, FILL_FRACTION_RANGE),
        instruction=template.format(cup=cup.display_name(), colour=colour),
    )
