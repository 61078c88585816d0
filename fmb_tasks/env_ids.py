"""The FMB env ids and their defaults: a leaf that both registries read (gymnasium's in
``fmb_tasks.registration``, ManiSkill's in the task file), so neither imports the other."""

from __future__ import annotations

from typing import Any

ENV_ID = "FMB-CupTransport-v1"
# Not the benchmark protocol: the rigid task alone, for fast iteration and for stock baselines
# that take an env id but no env kwargs. Rows measured on it must say so.
NO_LIQUID_ENV_ID = "FMB-CupTransport-NoLiquid-v1"
MAX_EPISODE_STEPS = 300
ENV_VARIANTS: dict[str, dict[str, Any]] = {ENV_ID: {}, NO_LIQUID_ENV_ID: {"fluid": False}}
