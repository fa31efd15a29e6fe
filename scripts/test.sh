#!/usr/bin/env bash
# The one test command (README): the whole pytest suite on the project's venv.
set -euo pipefail
cd "$(dirname "$0")/.."
exec .venv/bin/python -m pytest -q "$@"
