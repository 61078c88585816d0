#!/usr/bin/env bash
# Set up (idempotent), lint and run the whole test suite. Extra flags go to pytest.
set -euo pipefail
repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$repo_root/scripts/setup.sh"
cd "$repo_root"
.venv/bin/ruff check .
exec .venv/bin/python -m pytest "$@"
