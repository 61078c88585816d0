"""The floor any method must beat: uniform random joint-position deltas."""

from __future__ import annotations

from typing import Any

import torch

from policies.base import Policy


class RandomPolicy(Policy):
    """Uniform random joint-position deltas: the floor any method must beat."""

    control_mode = "pd_joint_delta_pos"
    name = "random"

    def reset(self, env: Any) -> None:
        self._space = env.action_space
        # Seeded from the episode so that reruns of the same trial act the same.
        self._space.seed(int(env.unwrapped._episode_seed[0]))

    def act(self, obs: Any, step: int) -> torch.Tensor:
        action = torch.as_tensor(self._space.sample(), dtype=torch.float32)
        return action.reshape(-1, action.shape[-1])
