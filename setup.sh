#!/usr/bin/env bash
# Set up AquaJEPA on a fresh Debian machine with Python 3.11: system libraries for headless
# rendering, a virtual environment at .venv, and the package (with test tools when --dev).
# Safe to rerun: each step is skipped when already done. Works as root (most containers have no
# sudo) and as a user with sudo.
#
#   bash setup.sh [--dev] [--system-only]
#     --dev          also pytest, ruff, Ray, Chromium (the report's browser test) and the [deploy] extra (ONNX)
#     --system-only  stop after the Debian packages (no .venv, no pip; tests/test_setup_script.py)
#   PYTHON=python3.X  the interpreter for .venv (default python3.11, else python3)
#   AQUAJEPA_TORCH    the torch requirement (default the CPU build torch==2.13.0)
set -euo pipefail
cd "$(dirname "$0")"
extras="" system_only=0
for arg in "$@"; do
  case "$arg" in
    --dev) extras="[dev,deploy]" ;;
    --system-only) system_only=1 ;;
    *) echo "setup.sh: unknown option '$arg' (expected --dev, --system-only)" >&2; exit 2 ;;
  esac
done

PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3

# Headless rendering (OSMesa on CPU); g++ and the Python headers for the fused CPU training kernel;
# the venv module (Debian ships it apart from Python); Chromium only for the report's browser test.
need=()
dpkg -s libosmesa6 >/dev/null 2>&1 || need+=(libosmesa6)
command -v g++ >/dev/null 2>&1 || need+=(g++)
if command -v "$PY" >/dev/null 2>&1; then
  # The packages of the interpreter .venv will use: python3-dev would bring the headers of the
  # system default, another version when PYTHON names a non-default one.
  py_info=$("$PY" -c 'import sys, sysconfig
print(f"{sys.version_info[0]}.{sys.version_info[1]}", sysconfig.get_paths()["include"])')
  read -r py_version py_include <<<"$py_info"
  [[ -f "$py_include/Python.h" ]] || need+=("python$py_version-dev")
  [[ -x .venv/bin/python ]] || "$PY" -c 'import ensurepip' >/dev/null 2>&1 || need+=("python$py_version-venv")
else
  need+=(python3 python3-dev python3-venv)  # Debian 12's python3 is 3.11
fi
if [[ -n "$extras" ]] && ! command -v chromium >/dev/null 2>&1; then need+=(chromium); fi

if ((${#need[@]})); then
  echo "setup.sh: installing Debian packages: ${need[*]}" >&2
  # As root run apt-get directly; otherwise through sudo. `env` carries DEBIAN_FRONTEND past sudo,
  # which drops the caller's environment.
  as_root=(env DEBIAN_FRONTEND=noninteractive)
  if [[ $(id -u) -ne 0 ]]; then
    if ! command -v sudo >/dev/null 2>&1; then
      echo "setup.sh: missing Debian packages ${need[*]}: run this as root or install sudo" >&2
      exit 1
    fi
    as_root=(sudo "${as_root[@]}")
  fi
  # Two statements, not `update && install`: under `set -e` a failure left of `&&` does not stop the script.
  "${as_root[@]}" apt-get update -qq
  "${as_root[@]}" apt-get install -y -qq "${need[@]}" >/dev/null
fi
if ((system_only)); then exit 0; fi

[[ -x .venv/bin/python ]] || "$PY" -m venv .venv
# CPU torch pinned first: an unpinned torch pulls a multi-GB CUDA build. GPU users: set
# AQUAJEPA_TORCH="torch" (or a CUDA wheel spec) before running this script.
.venv/bin/pip install -q --disable-pip-version-check "${AQUAJEPA_TORCH:-torch==2.13.0}"
.venv/bin/pip install -q --disable-pip-version-check -e ".${extras}"
# Build the fused GroupNorm+GELU CPU kernel once (cached per CPU kind under ~/.cache/torch_extensions);
# without it training falls back to PyTorch's ops and runs slower (see docs/training.md).
.venv/bin/python -m aquajepa.models.fused || echo "setup.sh: continuing without the fused kernel" >&2
