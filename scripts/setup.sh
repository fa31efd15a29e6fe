#!/usr/bin/env bash
# One set-up command: a virtual environment at .venv with every pinned package
# and the project installed in editable mode. No Debian packages are needed
# beyond the Python 3.11 toolchain the machine ships.
set -euo pipefail
cd "$(dirname "$0")/.."
python3.11 -m venv .venv 2>/dev/null || python3 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
# torch first and alone: pip must take the CPU wheel of 2.13.0 that lies on disk,
# never resolve a CUDA build for it as someone else's dependency.
.venv/bin/python -m pip install -q torch==2.13.0
.venv/bin/python -m pip install -q -e ".[test,bench]"
echo "set-up done: $(.venv/bin/python -c 'import torch, ray, numba; print("torch", torch.__version__, "ray", ray.__version__, "numba", numba.__version__)')"
