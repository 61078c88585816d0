"""Which config of its split each env gets at a reset: ``options["config_index"]`` when given,
else the episode seed modulo the split's size (``fmb_tasks.splits``)."""

from __future__ import annotations

from typing import Any

import numpy as np
from mani_skill.utils import common

from fmb_tasks.splits import EpisodeConfig, episode_config, num_configs


def requested_config_indices(split: str, seed: Any, options: dict,
                             count: int) -> list[int] | None:
    """The config index of each of the ``count`` envs being reset, or None when the reset
    names neither configs nor seeds (the loaded configs stay)."""
    total = num_configs(split)
    if "config_index" in options:
        raw = np.atleast_1d(np.asarray(options["config_index"], dtype=np.int64))
        if raw.shape != (count,):
            raise ValueError(f"config_index must be one index per reset env ({count}), "
                             f"got {raw.tolist()}")
        for i in raw:
            if not 0 <= i < total:
                raise ValueError(f"config index {int(i)} out of range for split "
                                 f"{split!r}: valid indices are 0..{total - 1}")
        return raw.tolist()
    if seed is None:
        return None
    # Seeds may come as CUDA tensors (ManiSkill's batched GPU replay passes them so).
    seeds = np.atleast_1d(np.asarray(common.to_numpy(seed)).astype(np.int64))
    if seeds.size == 1 and count > 1:
        # Same derivation as BaseEnv._set_episode_rng for a single seed and many envs.
        extra = np.random.RandomState(int(seeds[0])).randint(2**31, size=(count - 1,))
        seeds = np.concatenate([seeds, extra])
    return (seeds % total).tolist()


def configs_for_seeds(split: str, episode_seeds: Any) -> list[EpisodeConfig]:
    """The config each env's episode seed picks."""
    total = num_configs(split)
    return [episode_config(split, int(s) % total) for s in episode_seeds]
