"""The policy interface every FMB method implements, and the registry the tools look names up in.

A policy declares the control mode its actions are in, is reset at the start of each episode
with the env (privileged references may read the simulator; learned policies must only use
``obs``), and maps a batched observation to either one action ``(num_envs, action_dim)`` or an
action chunk ``(num_envs, horizon, action_dim)`` that the caller executes step by step.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from pathlib import Path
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


class ScriptedPolicy(Policy):
    """The privileged waypoint reference (``policies.scripted``) behind the interface."""

    control_mode = "pd_ee_pose"
    name = "scripted"

    def reset(self, env: Any) -> None:
        from policies.scripted import ScriptedTransportPolicy

        self._script = ScriptedTransportPolicy(control_dt=env.unwrapped.control_dt)
        self._script.reset(env)

    @property
    def num_steps(self) -> int:
        return self._script.num_steps

    def act(self, obs: Any, step: int) -> torch.Tensor:
        return self._script.act(min(step, self._script.num_steps))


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


def _expert(**options: Any) -> Policy:
    from policies.expert import ExpertPolicy

    return ExpertPolicy(**options)


POLICIES: dict[str, Callable[..., Policy]] = {
    "expert": _expert,
    "scripted": ScriptedPolicy,
    "random": RandomPolicy,
}


RUNNABLE_TYPES = ("ldp", "dp", "hierarchical")


def make_policy(name_or_checkpoint: str, **kwargs: Any) -> Policy:
    """A registered policy by name, or a trained policy from a checkpoint file.

    Checkpoints of ``policy_type`` "ldp" or "dp" load as :class:`policies.chunk_policy.
    ChunkPolicy`; ``kwargs`` go to its loader (``goal`` or ``goal_provider``, execution
    overrides). A registered policy gets ``kwargs`` as constructor arguments.
    A "hierarchical" spec file (``scripts/make_hierarchical.py``) loads the keyframe policy
    and its low level as :class:`policies.hierarchical.HierarchicalPolicy`; ``kwargs`` are
    execution overrides on top of the spec's.
    """
    if name_or_checkpoint in POLICIES:
        try:
            return POLICIES[name_or_checkpoint](**kwargs)
        except TypeError as err:  # an option the registered policy does not take
            raise ValueError(f"policy {name_or_checkpoint!r} does not take options "
                             f"{sorted(kwargs)}: {err}") from err
    path = Path(name_or_checkpoint)
    if path.suffix in (".pt", ".ckpt") or path.exists():
        if not path.is_file():
            raise FileNotFoundError(f"checkpoint {path} does not exist")
        from policies.common.checkpoint import checkpoint_type

        kind = checkpoint_type(path)
        if kind == "hierarchical":
            from policies.hierarchical import load_hierarchical_policy

            return load_hierarchical_policy(path, **kwargs)
        if kind == "keyframe":
            raise ValueError(f"{path} is a keyframe (high-level) checkpoint: it proposes goal "
                             f"poses but does not act. Pair it with a low-level LDP/DP: "
                             f"python -m scripts.make_hierarchical --keyframe {path} "
                             f"--low-level LOW.pt --out SPEC.pt; runnable checkpoint types: "
                             f"{', '.join(RUNNABLE_TYPES)}")
        if kind not in ("ldp", "dp", "vae"):  # the low-level loader explains a 'vae'
            raise ValueError(f"{path} holds policy type {kind!r}; runnable checkpoint types: "
                             f"{', '.join(RUNNABLE_TYPES)}")
        from policies.chunk_policy import load_chunk_policy

        return load_chunk_policy(path, **kwargs)
    raise ValueError(f"unknown policy {name_or_checkpoint!r}; registered policies: "
                     f"{', '.join(POLICIES)}, or a checkpoint path (.pt/.ckpt) of an LDP, a DP "
                     f"or a hierarchical spec (scripts/make_hierarchical.py)")
