#!/usr/bin/env bash
# One set-up command: a virtual environment at .venv with every pinned package
# and the project installed in editable mode. Training needs no Debian package
# beyond the Python 3.11 toolchain the machine ships; two tests do: a real
# Prometheus server scrapes a run and a headless Chromium loads the dashboard
# (docs/OPERATIONS.md). They are installed only when missing (idempotent), and
# where apt-get cannot run those tests skip with a reason instead.
set -euo pipefail
cd "$(dirname "$0")/.."
missing=""
command -v prometheus >/dev/null 2>&1 || missing="$missing prometheus"
command -v chromium >/dev/null 2>&1 || missing="$missing chromium"
if [ -n "$missing" ]; then
  if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    export DEBIAN_FRONTEND=noninteractive
    { apt-get update -q && apt-get install -y -q --no-install-recommends $missing; } \
      || echo "warning: apt-get could not install$missing; the Prometheus and browser tests will skip"
  else
    echo "warning:$missing not installed (needs root and apt-get); the Prometheus and browser tests will skip"
  fi
fi
python3.11 -m venv .venv 2>/dev/null || python3 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
# torch first and alone: pip must take the CPU wheel of 2.13.0 that lies on disk,
# never resolve a CUDA build for it as someone else's dependency.
.venv/bin/python -m pip install -q torch==2.13.0
.venv/bin/python -m pip install -q -e ".[test,bench,sb3]"
echo "set-up done: $(.venv/bin/python -c 'import torch, ray, numba; print("torch", torch.__version__, "ray", ray.__version__, "numba", numba.__version__)')"
