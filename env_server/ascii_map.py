"""ASCII maps for hand-made arenas.

Legend: ``#`` wall, ``.`` floor, ``A`` agent, ``B`` box cell (every box is a
2x2 block of ``B``), ``G`` goal cell. Agents are numbered in reading order
(row-major) ``agent_0, agent_1, ...``; boxes in reading order of their anchors
(top-left cells). Blank lines and trailing spaces are ignored.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from env_server.constants import UNREACHABLE
from env_server.errors import BoxPushError
from env_server.layout import Layout
from env_server.potential import box_potential

LEGEND = {"#": "wall", ".": "floor", "A": "agent", "B": "box cell", "G": "goal"}


def parse_ascii(text: str) -> Layout:
    """Parse an ASCII map into a Layout with fixed agent and box starts.

    Raises BoxPushError naming the row/column of the first problem: unknown
    character, ragged rows, open border, a ``B`` that is not part of a 2x2
    block, or a box that cannot be pushed to any goal.
    """
    rows = [line.rstrip() for line in text.splitlines() if line.strip()]
    if not rows:
        raise BoxPushError("ASCII map is empty")
    width = len(rows[0])
    for r, line in enumerate(rows):
        if len(line) != width:
            raise BoxPushError(f"ASCII map row {r} has {len(line)} characters, row 0 has {width}")
        for c, ch in enumerate(line):
            if ch not in LEGEND:
                raise BoxPushError(
                    f"ASCII map has unknown character {ch!r} at row {r}, column {c} "
                    f"(legend: {', '.join(f'{k} {v}' for k, v in LEGEND.items())})"
                )
    grid = np.array([list(line) for line in rows])
    walls = grid == "#"
    if not (walls[0].all() and walls[-1].all() and walls[:, 0].all() and walls[:, -1].all()):
        raise BoxPushError("ASCII map border must be '#' on every side")
    agents = np.argwhere(grid == "A").astype(np.int16)  # argwhere is row-major: reading order
    boxes = _box_anchors(grid == "B")
    goals = np.argwhere(grid == "G").astype(np.int16)
    if len(goals) == 0:
        raise BoxPushError("ASCII map has no goal cell 'G'")
    if len(agents) == 0 or len(boxes) == 0:
        raise BoxPushError(f"ASCII map needs at least one 'A' and one 2x2 'B' box, found {len(agents)} and {len(boxes)}")
    layout = Layout(walls=walls, goals=goals, n_agents=len(agents), n_boxes=len(boxes), agents=agents, boxes=boxes)
    potential = box_potential(layout.walls, layout.goal_mask)
    for i, (r, c) in enumerate(boxes):
        if potential[r, c] >= UNREACHABLE:
            raise BoxPushError(f"box {i} at anchor (row {r}, column {c}) cannot be pushed to any goal")
    return layout


def load_ascii(path: str | Path) -> Layout:
    """Read and parse an ASCII map file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise BoxPushError(f"cannot read map file {str(path)!r}: {err.strerror}") from None
    except UnicodeDecodeError:
        raise BoxPushError(f"map file {str(path)!r} is not a text file (an ASCII map of # . A B G)") from None
    return parse_ascii(text)


def _box_anchors(box_cells: np.ndarray) -> np.ndarray:
    """Split box cells into 2x2 blocks, scanning in reading order; int16 [M, 2] anchors."""
    claimed = np.zeros_like(box_cells)
    anchors: list[tuple[int, int]] = []
    for r, c in np.argwhere(box_cells):
        if claimed[r, c]:
            continue
        block = box_cells[r : r + 2, c : c + 2]
        if block.shape != (2, 2) or not block.all() or claimed[r : r + 2, c : c + 2].any():
            raise BoxPushError(f"box cell 'B' at row {r}, column {c} is not the top-left of a 2x2 block of 'B'")
        claimed[r : r + 2, c : c + 2] = True
        anchors.append((int(r), int(c)))
    return np.array(anchors, dtype=np.int16).reshape(-1, 2)


def to_ascii(layout: Layout, agents: np.ndarray | None = None, boxes: np.ndarray | None = None) -> str:
    """Draw a layout (and optionally agent cells / box anchors) back as ASCII."""
    grid = np.where(layout.walls, "#", ".").astype("<U1")
    grid[layout.goals[:, 0], layout.goals[:, 1]] = "G"
    agents = layout.agents if agents is None else agents
    boxes = layout.boxes if boxes is None else boxes
    if boxes is not None:
        for r, c in boxes:
            grid[r : r + 2, c : c + 2] = "B"
    if agents is not None:
        grid[agents[:, 0], agents[:, 1]] = "A"
    return "\n".join("".join(row) for row in grid) + "\n"
