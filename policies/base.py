"""The policy interface every FMB method implements (the registry is ``policies.registry``).

A policy declares the control mode its actions are in, is reset at the start of each episode
with the env (privileged references may read the simulator; learned policies must only use
``obs``), and maps a batched observation to either one action ``(num_envs, action_dim)`` or an
action chunk ``(num_envs, horizon, action_dim)`` that the caller executes step by step.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import torch


class Policy(ABC):
    control_mode: str
    name: str

    @abstractmethod
    def reset(self, env: Any) -> None:
        """Start a new episode; ``env`` is the (wrapped) gym env that was just reset."""

    @abstractmethod
    def act(self, obs: Any, step: int) -> torch.Tensor:
        """Action (num_envs, action_dim) or chunk (num_envs, horizon, action_dim)."""


__all__ = ["Policy"]
