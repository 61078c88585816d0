"""What the preset-driven train scripts (scripts/train_{vae,ldp,dp}.py) share on the command
line: the preset chooser in front of their options, and the check that demos were given."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import tyro

Args = TypeVar("Args")
Config = TypeVar("Config")


def preset_cli(presets: dict[str, Config], args: Callable[[Config], Args]
               ) -> Callable[[], Args]:
    """A parser for ``fmb_tasks.cli.run``: the first argument names one of ``presets``, and
    the options override the fields of ``args(preset)``."""
    return lambda: tyro.extras.overridable_config_cli(
        {name: (f"the {name} configuration", args(cfg)) for name, cfg in presets.items()})


def require_data(data: list[Path]) -> None:
    if not data:
        raise ValueError("--data needs one or more demo .h5 files or folders")
