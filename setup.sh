#!/usr/bin/env bash
# Set up AquaJEPA on a fresh Debian machine with Python 3.11: system libraries for headless
# rendering, a virtual environment at .venv, and the package (with test tools when --dev).
# Safe to rerun: each step is skipped when already done.
set -euo pipefail
cd "$(dirname "$0")"
extras=""
[[ "${1:-}" == "--dev" ]] && extras="[dev]"

PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3

# Headless rendering (OSMesa on CPU); g++ and the Python headers for the fused CPU training kernel;
# Chromium only for the report's browser test.
need=()
dpkg -s libosmesa6 >/dev/null 2>&1 || need+=(libosmesa6)
command -v g++ >/dev/null 2>&1 || need+=(g++)
[[ -f "$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')/Python.h" ]] || need+=(python3-dev)
[[ -n "$extras" ]] && ! command -v chromium >/dev/null 2>&1 && need+=(chromium)
if ((${#need[@]})); then
  # As root run apt-get directly (most containers have no sudo); otherwise through sudo. `env` carries
  # DEBIAN_FRONTEND past sudo, which drops the caller's environment.
  as_root=(env DEBIAN_FRONTEND=noninteractive); [[ $(id -u) -ne 0 ]] && as_root=(sudo "${as_root[@]}")
  "${as_root[@]}" apt-get update -qq && "${as_root[@]}" apt-get install -y -qq "${need[@]}" >/dev/null
fi

[[ -x .venv/bin/python ]] || "$PY" -m venv .venv
# CPU torch pinned first: an unpinned torch pulls a multi-GB CUDA build. GPU users: set
# AQUAJEPA_TORCH="torch" (or a CUDA wheel spec) before running this script.
.venv/bin/pip install -q --disable-pip-version-check "${AQUAJEPA_TORCH:-torch==2.13.0}"
.venv/bin/pip install -q --disable-pip-version-check -e ".${extras}"
# Build the fused GroupNorm+GELU CPU kernel once (cached per CPU kind under ~/.cache/torch_extensions);
# without it training falls back to PyTorch's ops and runs slower (see docs/training.md).
.venv/bin/python -m aquajepa.models.fused || echo "setup.sh: continuing without the fused kernel" >&2
