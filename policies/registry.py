"""The registry the tools look policies up in: registered names, and checkpoint dispatch."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from policies.base import Policy
from policies.random_policy import RandomPolicy
from policies.scripted import ScriptedPolicy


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
    execution overrides on top of the spec's. A pretrained folder (``config.json`` +
    ``model.safetensors``, ``scripts/export_policy.py``) of any of these loads the same way.
    """
    if name_or_checkpoint in POLICIES:
        try:
            return POLICIES[name_or_checkpoint](**kwargs)
        except TypeError as err:  # an option the registered policy does not take
            raise ValueError(f"policy {name_or_checkpoint!r} does not take options "
                             f"{sorted(kwargs)}: {err}") from err
    path = Path(name_or_checkpoint)
    if path.suffix in (".pt", ".ckpt") or path.exists():
        if not path.exists():
            raise FileNotFoundError(f"checkpoint {path} does not exist")
        from policies.training.checkpoint import checkpoint_type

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
