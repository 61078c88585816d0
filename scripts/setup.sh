#!/usr/bin/env bash
# One-shot, idempotent set-up for a fresh Debian 12 machine (CPU only or with a GPU):
#   1. a Vulkan driver SAPIEN accepts (it needs one even for state-only envs),
#   2. the virtual environment at .venv/ with the project installed in editable mode.
# Re-running it is cheap: each step checks whether it is already done.
set -euo pipefail
repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo_root"

as_root() {
    if [ "$(id -u)" -eq 0 ]; then "$@"; elif command -v sudo >/dev/null; then sudo "$@"; else
        echo "setup: need root (or sudo) to run: $*" >&2; exit 1; fi
}

# --- 1. Vulkan -------------------------------------------------------------------------------
# Debian 12's Mesa 22.3 lavapipe is rejected by SAPIEN ("Failed to find a supported physical
# device"); Mesa 25 from bookworm-backports works on the CPU. A machine with an NVIDIA driver
# brings its own Vulkan ICD and needs nothing.
mesa_version="$(dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null || true)"
has_nvidia_icd=0
if ls /usr/share/vulkan/icd.d/nvidia_icd.json /etc/vulkan/icd.d/nvidia_icd.json >/dev/null 2>&1; then
    has_nvidia_icd=1
fi
if [ "$has_nvidia_icd" -eq 0 ] && ! dpkg --compare-versions "${mesa_version:-0}" ge 25; then
    echo "setup: installing Mesa 25 Vulkan drivers from bookworm-backports"
    codename="$(. /etc/os-release && echo "${VERSION_CODENAME:-bookworm}")"
    if [ "$codename" != "bookworm" ]; then
        echo "setup: expected Debian 12 (bookworm), found '$codename'; install a Vulkan driver" \
             "(Mesa >= 25 lavapipe or a GPU driver) by hand" >&2
        exit 1
    fi
    list=/etc/apt/sources.list.d/fmb-bookworm-backports.list
    if ! grep -rqs "bookworm-backports" /etc/apt/sources.list /etc/apt/sources.list.d/; then
        echo "deb http://deb.debian.org/debian bookworm-backports main" | as_root tee "$list" >/dev/null
    fi
    as_root apt-get update -qq
    as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq -t bookworm-backports \
        mesa-vulkan-drivers libvulkan1 >/dev/null
fi

# --- 2. Python environment -------------------------------------------------------------------
python_bin="${PYTHON:-python3.11}"
command -v "$python_bin" >/dev/null || python_bin=python3
if ! "$python_bin" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
    echo "setup: need Python 3.11, found $("$python_bin" --version 2>&1)" >&2
    exit 1
fi
# The stamp records the dependency spec the venv was built from; a changed pyproject.toml or a
# half-finished earlier install (no stamp) triggers a reinstall into the same venv.
stamp=.venv/.fmb-setup-stamp
want="$(sha256sum pyproject.toml | cut -d' ' -f1)"
# A venv whose creation failed half-way (e.g. no ensurepip) has a python but no pip: rebuild it.
if [ -e .venv ] && ! .venv/bin/python -m pip --version >/dev/null 2>&1; then
    echo "setup: .venv is broken (no working pip); recreating it"
    rm -rf .venv
fi
if [ -x .venv/bin/python ] && [ "$(cat "$stamp" 2>/dev/null)" = "$want" ]; then
    echo "setup: .venv is complete"
else
    echo "setup: building .venv (first time takes about a minute)"
    [ -x .venv/bin/python ] || "$python_bin" -m venv .venv
    .venv/bin/python -m pip install -q --upgrade pip >/dev/null
    .venv/bin/python -m pip install -q -e ".[dev,cluster]"
    echo "$want" > "$stamp"
fi
