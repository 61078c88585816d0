"""Gymnasium registration of the FMB envs without importing ManiSkill or SAPIEN.

``import fmb_tasks`` registers the ids below with gymnasium, pointing at a factory that
imports the task (which registers it with ManiSkill's own registry) only when an env is made.
So the light parts of the package (cups, splits, language, metrics) import with numpy and
trimesh alone, and ``gym.make`` behaves as for any ManiSkill env: ManiSkill's ``make`` builds
it and its ``TimeLimitWrapper`` ends episodes.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import gymnasium as gym
from gymnasium.envs.registration import WrapperSpec

from fmb_tasks.env_ids import ENV_VARIANTS, MAX_EPISODE_STEPS


def make(env_id: str, **kwargs: Any) -> Any:
    """gymnasium's entry point: import the task (registering it with ManiSkill), then build
    it with ManiSkill's ``make``."""
    from mani_skill.utils.registration import make as maniskill_make

    import fmb_tasks.envs.cup_transport  # noqa: F401  (registers the variants with ManiSkill)

    return maniskill_make(env_id, **kwargs)


def register_envs() -> None:
    for env_id, defaults in ENV_VARIANTS.items():
        if env_id in gym.registry:
            continue
        gym.register(
            env_id, entry_point=partial(make, env_id=env_id),
            max_episode_steps=MAX_EPISODE_STEPS,
            disable_env_checker=True,  # as ManiSkill: observation spaces are built at reset
            kwargs=dict(defaults),
            additional_wrappers=(WrapperSpec(
                "MSTimeLimit", entry_point="mani_skill.utils.registration:TimeLimitWrapper",
                kwargs=dict(max_episode_steps=MAX_EPISODE_STEPS)),))
