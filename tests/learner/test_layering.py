"""The learner's tests need no actors package (docs/INTERFACES.md, "Levels"): their batches come from the world
(``world_batches.py``), and what tests an actor lives under tests/actors.

The static half, that no module of ``learner`` or ``tests.learner`` imports ``actors`` (directly, lazily or
through another module), is the import contract's (``pyproject.toml``: the ``levels`` and ``learner-tests``
contracts, run by tests/test_import_contract.py). What a contract cannot see is checked here: that the modules
really import, as pytest imports them, with ``actors`` made unimportable (an import by name from a string,
a plugin, a package ``__init__`` run on the way).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow  # starts a process (the fast lane starts none)
def test_the_learner_tests_import_without_the_actors_package() -> None:
    code = (
        "import importlib, importlib.abc, pathlib, sys\n"
        "class NoActors(importlib.abc.MetaPathFinder):\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] == 'actors' or name.startswith('tests.actors'):\n"
        "            raise ImportError(f'the learner tests imported {name}')\n"
        "sys.meta_path.insert(0, NoActors())\n"
        "files = sorted(pathlib.Path('tests/learner').glob('*.py'))\n"
        "assert len(files) > 15, files\n"
        "for f in files:\n"
        "    importlib.import_module('tests.learner.' + f.stem)\n"
        "assert not [m for m in sys.modules if m.split('.')[0] == 'actors']\n"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=240,
                          env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert done.returncode == 0, done.stderr[-2000:]
