"""The import contract of pyproject.toml holds: every arrow points down the levels and no files import in a circle.

``lint-imports`` (import-linter, pinned in the ``test`` extra) reads ``[tool.importlinter]``; this runs the same
check in process, so that the suite, and with it CI (``.ci/run``), fails on an import back up the stack. The
project's own ``acyclic`` contract type is tested here on small graphs of its own.
"""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import grimp
import pytest
from importlinter import configuration
from importlinter.application import use_cases

from tests.import_contracts import import_cycles, one_circle

ROOT = Path(__file__).resolve().parents[1]


def test_the_import_contract_is_kept(capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(ROOT)  # the packages and the contract type are found from the repository root
    configuration.configure()  # what the lint-imports command does first: its file reader, graph builder, printer
    kept = use_cases.lint_imports(config_filename=str(ROOT / "pyproject.toml"), cache_dir=None)
    report = capsys.readouterr().out
    contracts = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]
    assert kept, report
    assert f"Contracts: {len(contracts)} kept, 0 broken." in report
    assert {c["type"] for c in contracts} >= {"layers", "acyclic"}


@pytest.mark.slow
def test_the_lint_imports_command_passes_as_a_developer_runs_it() -> None:
    """The console script itself, from the repository root (a process of its own: the full suite and CI only)."""
    command = Path(sys.executable).with_name("lint-imports")
    done = subprocess.run([str(command), "--no-cache"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-2000:]
    assert " 0 broken." in done.stdout


def test_every_package_of_the_project_is_in_the_contract() -> None:
    """A new top-level package must get its level: the contract names exactly what pyproject.toml installs (and
    the tests, which no level constrains but the cycle and learner-test contracts check)."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    installed = {name.rstrip("*") for name in project["tool"]["setuptools"]["packages"]["find"]["include"]}
    linted = set(project["tool"]["importlinter"]["root_packages"])
    assert linted == installed | {"tests"}
    levels = next(c for c in project["tool"]["importlinter"]["contracts"] if c["id"] == "levels")
    assert {name.strip() for layer in levels["layers"] for name in layer.split("|")} == installed


def _graph(*imports: tuple[str, str]) -> grimp.ImportGraph:
    graph = grimp.ImportGraph()
    for importer, imported in imports:
        graph.add_import(importer=importer, imported=imported)
    return graph


def test_cycles_are_found_with_one_shortest_circle_each() -> None:
    graph = _graph(("p.a", "p.b"), ("p.b", "p.c"), ("p.c", "p.a"), ("p.b", "p.a"), ("p.c", "p.d"),
                   ("p.e", "p.f"), ("p.f", "p.e"), ("p.g", "p.e"))
    cycles = import_cycles(graph, set(graph.modules))
    assert cycles == [["p.a", "p.b", "p.c"], ["p.e", "p.f"]]
    assert one_circle(graph, cycles[0]) == ["p.a", "p.b", "p.a"]
    assert one_circle(graph, cycles[1]) == ["p.e", "p.f", "p.e"]


def test_a_graph_without_circles_has_no_cycles_and_modules_outside_are_ignored() -> None:
    graph = _graph(("p.a", "p.b"), ("p.b", "p.c"), ("p.a", "p.c"), ("q.x", "p.a"), ("p.c", "q.x"))
    assert import_cycles(graph, {"p.a", "p.b", "p.c"}) == []
    assert import_cycles(graph, set(graph.modules)) == [["p.a", "p.b", "p.c", "q.x"]]


def test_a_long_chain_does_not_hit_the_recursion_limit() -> None:
    chain = [(f"p.m{i}", f"p.m{i + 1}") for i in range(5000)]
    graph = _graph(*chain, ("p.m5000", "p.m0"))
    assert [len(c) for c in import_cycles(graph, set(graph.modules))] == [5001]
