"""``sosmarl scenarios``: print the scenario registry as an aligned table."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from env_server.scenarios import Scenario

NAME = "scenarios"

COLUMNS = ("name", "mode", "size", "boxes", "agents", "goals", "T", "map", "paper table")
"""Header of the table, one per column."""

_NUMERIC = frozenset({"boxes", "agents", "goals", "T"})
"""Columns aligned to the right."""


def add_parser(subparsers: argparse._SubParsersAction) -> str:
    subparsers.add_parser(
        NAME,
        help="list the registered scenarios (every setting of the paper's tables)",
        description="List the scenario registry: name, mode, map size, counts, step limit T, map kind and the "
        "paper table each setting reproduces. Use a name with `--scenario NAME`.",
    )
    return NAME


def run(args: argparse.Namespace) -> int:
    # Imported here: building the parser for `sosmarl --help` must stay light.
    from env_server.scenarios import list_scenarios

    print(format_table(list_scenarios()))
    return 0


def format_table(scenarios: Sequence[Scenario]) -> str:
    """The scenarios as a text table with a header row, columns separated by two spaces."""
    rows = [
        (
            s.name,
            s.mode.value,
            f"{s.height}x{s.width}",
            str(s.n_boxes),
            str(s.n_agents),
            str(s.n_goals),
            str(s.max_steps),
            s.map_kind.value,
            s.paper_table or "-",
        )
        for s in scenarios
    ]
    widths = [max(len(row[k]) for row in (COLUMNS, *rows)) for k in range(len(COLUMNS))]
    lines = []
    for row in (COLUMNS, *rows):
        cells = [
            cell.rjust(width) if column in _NUMERIC else cell.ljust(width)
            for column, cell, width in zip(COLUMNS, row, widths)
        ]
        lines.append("  ".join(cells).rstrip())
    return "\n".join(lines)
