"""The size figures of issue 25 hold: no module of the packages over 450 lines, no function over 80 lines or with
more than 8 parameters (``self``/``cls`` not counted), but for the exceptions named below with their reason.

An exception that is no longer needed fails too, so that the list only shrinks.
"""

from __future__ import annotations

import ast

from tests.project import PACKAGES, ROOT

MAX_MODULE_LINES = 450
MAX_FUNCTION_LINES = 80
MAX_PARAMETERS = 8
GENERATED = ("protos/sosmarl/v1/",)
"""protoc's output is not written by hand (scripts/gen_protos.py)."""

_KERNEL = ("a numba kernel: nopython code takes its arrays one by one (a record would be a jitclass or a tuple of "
           "arrays, another compiled signature for the world's hot loop, to be measured with bench_env.py)")
EXCEPTIONS: dict[str, str] = {
    "env_server/counterfactual.py::sweep_kernel": _KERNEL,
    "env_server/kernels.py::agent_phase": _KERNEL,
    "env_server/kernels.py::box_phase": _KERNEL,
    "env_server/kernels.py::finish_step": _KERNEL,
    "env_server/window.py::observe_batch": _KERNEL,
    "env_server/grid.py::load_branches": _KERNEL,
    "env_server/grid.py::replace_copies": _KERNEL,
    "env_server/placement.py::place_draws": _KERNEL,
    "actors/shaping.py::_agent_distances": _KERNEL,
    "env_server/pz_env.py::__init__": ("the PettingZoo env's keyword settings mirror BoxPushCore's one by one (layout, "
                                       "mode, T, x, far boxes, seed) plus its own render mode, name and backend"),
}
"""``file::function`` -> why it may be longer or take more parameters than the figures allow."""


def _sources() -> list[tuple[str, str]]:
    found = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            if not rel.startswith(GENERATED):
                found.append((rel, path.read_text(encoding="utf-8")))
    return found


def _parameters(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    args = node.args
    names = [a.arg for a in (*args.posonlyargs, *args.args, *args.kwonlyargs)]
    if names and names[0] in ("self", "cls"):
        names = names[1:]
    return len(names) + (args.vararg is not None) + (args.kwarg is not None)


def _oversized_functions() -> dict[str, str]:
    found = {}
    for rel, text in _sources():
        for node in ast.walk(ast.parse(text, rel)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines, params = node.end_lineno - node.lineno + 1, _parameters(node)
                if lines > MAX_FUNCTION_LINES or params > MAX_PARAMETERS:
                    found[f"{rel}::{node.name}"] = f"{lines} lines, {params} parameters (line {node.lineno})"
    return found


def test_no_module_of_the_packages_is_over_450_lines() -> None:
    sources = _sources()
    assert len(sources) > 100
    assert {rel: len(text.splitlines()) for rel, text in sources if len(text.splitlines()) > MAX_MODULE_LINES} == {}


def test_no_function_is_over_80_lines_or_8_parameters_but_the_named_exceptions() -> None:
    found = _oversized_functions()
    assert {name: size for name, size in found.items() if name not in EXCEPTIONS} == {}
    assert [name for name in EXCEPTIONS if name not in found] == [], "an exception no longer needed: remove it"
