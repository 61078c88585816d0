"""Shared fixtures. Envs are expensive on CPU (each scene rebuild takes a second or two), so
tests share a few module-scoped instances and reset them as they need."""

from __future__ import annotations

import os
import tempfile

# Keep generated assets out of the user's cache and make tests independent of earlier runs.
os.environ.setdefault("FMB_ASSET_DIR", tempfile.mkdtemp(prefix="fmb-test-assets-"))
