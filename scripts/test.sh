#!/usr/bin/env bash
# Set up (idempotent), lint and run the whole test suite on every core (FMB_TEST_WORKERS
# processes, default: the machine's core count; 0 runs in this process). Extra flags go to
# pytest.
set -euo pipefail
repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$repo_root/scripts/setup.sh"
cd "$repo_root"
.venv/bin/ruff check .
workers="${FMB_TEST_WORKERS:-$(nproc)}"
# Each worker limits its math libraries to one thread: workers x threads stays at the cores.
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
exec .venv/bin/python -m pytest -n "$workers" --dist loadfile --no-loadscope-reorder --durations=15 "$@"
