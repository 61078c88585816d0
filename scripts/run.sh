#!/usr/bin/env bash
# Set up (idempotent) and run FMB's main job with its small default. Extra flags go to the job,
# e.g. `bash scripts/run.sh --out outputs/showcase --splits in_domain ood_object`.
set -euo pipefail
repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$repo_root/scripts/setup.sh"
cd "$repo_root"
exec .venv/bin/python scripts/main_job.py "$@"
