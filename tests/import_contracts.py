"""An import-linter contract type of the project's own: no circle of imports between the files of the packages.

import-linter 2.1 checks layers, independence and forbidden imports, not cycles between modules; the
``acyclic`` contract of ``pyproject.toml`` (``[tool.importlinter]``, ``contract_types``) fills that gap, so
that ``lint-imports`` alone checks both halves of "every arrow points down". Imports inside functions and
under ``TYPE_CHECKING`` count like any other (a type-only import still ties the two files together).

lint-imports puts the working directory on ``sys.path``, so the type is found as ``tests.import_contracts``
when it runs from the repository root (as ``tests/test_import_contract.py`` runs it).
"""

from __future__ import annotations

from grimp import ImportGraph
from importlinter import Contract, ContractCheck, fields, output


def import_cycles(graph: ImportGraph, modules: set[str]) -> list[list[str]]:
    """The strongly connected components of more than one module among ``modules``, each sorted, in order.

    Tarjan's algorithm, iterative: the packages' import graph is deep enough for Python's recursion limit.
    """
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for root in sorted(modules):
        if root in index:
            continue
        work = [(root, iter(sorted(graph.find_modules_directly_imported_by(root) & modules)))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.find_modules_directly_imported_by(child) & modules))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return sorted(found)


def one_circle(graph: ImportGraph, component: list[str]) -> list[str]:
    """The shortest circle ``a -> b -> ... -> a`` through the first module ``a`` of ``component`` (for the report)."""
    start = component[0]
    best: list[str] = []
    for step in sorted(graph.find_modules_directly_imported_by(start) & set(component)):
        back = graph.find_shortest_chain(importer=step, imported=start)
        if back and (not best or len(back) + 1 < len(best)):
            best = [start, *back]
    return best


class AcyclicContract(Contract):
    """No module of ``containers`` (default: every root package) imports itself through other modules.

    Options: ``containers`` (the packages whose modules are checked together; a circle through any of
    them counts).
    """

    containers = fields.ListField(subfield=fields.StringField(), required=False)

    def check(self, graph: ImportGraph, verbose: bool) -> ContractCheck:
        roots = self.containers or self.session_options["root_packages"]
        modules = {name for root in roots for name in graph.find_descendants(root) | {root}}
        cycles = import_cycles(graph, modules)
        circles = [one_circle(graph, component) for component in cycles]
        return ContractCheck(kept=not cycles, metadata={"cycles": cycles, "circles": circles})

    def render_broken_contract(self, check: ContractCheck) -> None:
        for component, circle in zip(check.metadata["cycles"], check.metadata["circles"]):
            output.print_error(f"{len(component)} modules import each other: {', '.join(component)}", bold=True)
            output.indent_cursor()
            output.print_error(" -> ".join(circle), bold=False)
            output.new_line()
