"""The model types checkpoints name: each policy package registers how to build its model from
a checkpoint's config under its ``policy_type`` (LeRobot's factory, without an if/elif), so the
checkpoint code here needs no import from the packages above it."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from torch import nn

ModelBuilder = Callable[[dict[str, Any]], nn.Module]

MODEL_TYPES: dict[str, ModelBuilder] = {}


def register_model_type(policy_type: str, build: ModelBuilder) -> None:
    """Make checkpoints of ``policy_type`` loadable: ``build(config)`` returns the model with
    fresh weights (``config`` is the checkpoint's ``config`` dict)."""
    if policy_type in MODEL_TYPES and MODEL_TYPES[policy_type] is not build:
        raise ValueError(f"policy type {policy_type!r} is registered twice")
    MODEL_TYPES[policy_type] = build


def model_builder(policy_type: str) -> ModelBuilder:
    """The registered builder of ``policy_type``; a one-line error naming the valid types.

    The policy packages have registered by now: importing this module ran ``policies``'s
    ``__init__``, which imports them."""
    if policy_type not in MODEL_TYPES:
        raise ValueError(f"unknown policy type {policy_type!r}; valid: {sorted(MODEL_TYPES)}")
    return MODEL_TYPES[policy_type]
