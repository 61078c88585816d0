"""Shared entry point of the scripts: tyro parses the arguments, and a bad input (a value the
code rejects, a missing or unwritable file) ends with one line on stderr and exit status 2,
not a traceback. Other errors are bugs and keep their traceback."""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import tyro

from fmb_tasks.ray_backend import RayBackendError

Args = TypeVar("Args")
USER_ERRORS = (ValueError, OSError, KeyError, RayBackendError)


def run(main: Callable[[Args], None], args_type: type[Args] | Callable[[], Args]) -> None:
    """``main(tyro.cli(args_type))`` with user errors reported as one line; ``args_type`` may
    also be a function that parses the command line itself (e.g. a preset chooser)."""
    prog = Path(sys.argv[0]).name
    args = tyro.cli(args_type) if isinstance(args_type, type) else args_type()
    try:
        main(args)
    except USER_ERRORS as error:
        message = error.args[0] if isinstance(error, KeyError) and error.args else error
        print(f"{prog}: error: {message}", file=sys.stderr)
        sys.exit(2)
