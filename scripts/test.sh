#!/usr/bin/env bash
# The one test command (README): the whole pytest suite on the project's venv.
# --fast: the fast lane, without the tests marked ray, redis or slow (pyproject.toml); other arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
if [[ "${1:-}" == "--fast" ]]; then
  shift
  exec .venv/bin/python -m pytest -q -m "not ray and not redis and not slow" "$@"
fi
exec .venv/bin/python -m pytest -q "$@"
