"""What the project consists of, read from pyproject.toml: the one list of its packages that tests walk."""

from __future__ import annotations

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
"""The repository root."""
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
"""pyproject.toml, parsed."""
PACKAGES: tuple[str, ...] = tuple(name.rstrip("*") for name in PYPROJECT["tool"]["setuptools"]["packages"]["find"]["include"])
"""The top-level packages the project installs (each with its level in the import contract)."""
