"""Shared fixtures. Envs are expensive on CPU (each scene rebuild takes a second or two), so
tests share a few module-scoped instances and reset them as they need."""

from __future__ import annotations

import os
import tempfile

# Keep generated assets out of the user's cache and make tests independent of earlier runs.
os.environ.setdefault("FMB_ASSET_DIR", tempfile.mkdtemp(prefix="fmb-test-assets-"))


# Modules whose tests take minutes, longest first (``--durations`` on a 2-core machine). They
# are collected first so that pytest-xdist (``--dist loadfile``, one module per worker at a
# time) starts them first, and the short modules fill in the gaps at the end instead of one
# long module starting last and running alone.
LONG_MODULES = (
    "datagen/test_pipeline.py",
    "test_spill_onset.py",
    "datagen/test_resume.py",
    "test_evaluation.py",
    "fluid/test_slosh_theory.py",
    "test_ray_backend.py",
)


def pytest_collection_modifyitems(items: list) -> None:
    tests_dir = os.path.dirname(os.path.abspath(__file__))

    def rank(item) -> int:
        path = os.path.relpath(str(item.path), tests_dir)
        return LONG_MODULES.index(path) if path in LONG_MODULES else len(LONG_MODULES)

    items.sort(key=rank)  # stable: each module keeps its own order
