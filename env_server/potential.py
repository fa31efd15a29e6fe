"""The paper's "potential energy map": push distance of a box to the nearest goal.

The potential lives in the box's configuration space: the anchors (top-left
cells) where a 2x2 box fits on floor. A push from anchor ``a`` in direction
``d`` is possible when the box fits at ``a + d`` and both pusher cells behind
the box (on the side opposite to ``d``) are floor: a refinement of the paper's
plain Dijkstra, since a box against a wall can never be pushed away from it.
All moves cost one, so Dijkstra is a breadth-first search, run backwards from
the goal anchors (anchors whose footprint covers a goal cell).
"""

from __future__ import annotations

import numba
import numpy as np

from env_server.constants import UNREACHABLE


@numba.njit(cache=True)
def _fits(walls: np.ndarray, r: int, c: int) -> bool:
    h, w = walls.shape
    if r < 0 or c < 0 or r + 1 >= h or c + 1 >= w:
        return False
    return not (walls[r, c] or walls[r, c + 1] or walls[r + 1, c] or walls[r + 1, c + 1])


@numba.njit(cache=True)
def _pushers_free(walls: np.ndarray, r: int, c: int, dr: int, dc: int) -> bool:
    """Both cells behind a box at anchor (r, c), for a push in direction (dr, dc), are floor."""
    h, w = walls.shape
    if dr != 0:
        pr = r + 2 if dr < 0 else r - 1
        if pr < 0 or pr >= h:
            return False
        return not (walls[pr, c] or walls[pr, c + 1])
    pc = c + 2 if dc < 0 else c - 1
    if pc < 0 or pc >= w:
        return False
    return not (walls[r, pc] or walls[r + 1, pc])


@numba.njit(cache=True)
def _bfs(walls: np.ndarray, goal_mask: np.ndarray, unreachable: int) -> np.ndarray:
    h, w = walls.shape
    pot = np.full((h, w), unreachable, dtype=np.int32)
    queue = np.empty(h * w, dtype=np.int64)
    head = 0
    tail = 0
    for r in range(h - 1):
        for c in range(w - 1):
            if _fits(walls, r, c) and (
                goal_mask[r, c] or goal_mask[r, c + 1] or goal_mask[r + 1, c] or goal_mask[r + 1, c + 1]
            ):
                pot[r, c] = 0
                queue[tail] = r * w + c
                tail += 1
    drs = (-1, 1, 0, 0)
    dcs = (0, 0, -1, 1)
    while head < tail:
        cell = queue[head]
        head += 1
        r1 = cell // w
        c1 = cell % w
        for k in range(4):
            # predecessor anchor r0 = r1 - d, pushed in direction d to reach r1
            dr = drs[k]
            dc = dcs[k]
            r0 = r1 - dr
            c0 = c1 - dc
            if not _fits(walls, r0, c0) or pot[r0, c0] != unreachable:
                continue
            if not _pushers_free(walls, r0, c0, dr, dc):
                continue
            pot[r0, c0] = pot[r1, c1] + 1
            queue[tail] = r0 * w + c0
            tail += 1
    return pot


def box_potential(walls: np.ndarray, goal_mask: np.ndarray) -> np.ndarray:
    """Push distance from every box anchor to the nearest goal.

    walls: bool [H, W]; goal_mask: bool [H, W].
    Returns int32 [H, W]: 0 at anchors whose footprint covers a goal, the
    number of pushes otherwise, ``UNREACHABLE`` where the box does not fit or
    cannot reach a goal.
    """
    walls = np.ascontiguousarray(walls, dtype=np.bool_)
    goal_mask = np.ascontiguousarray(goal_mask, dtype=np.bool_)
    return _bfs(walls, goal_mask, UNREACHABLE)


def anchor_fits(walls: np.ndarray) -> np.ndarray:
    """bool [H, W]: True at anchors where a 2x2 box lies entirely on floor."""
    floor = ~np.asarray(walls, dtype=bool)
    fits = np.zeros(floor.shape, dtype=bool)
    fits[:-1, :-1] = floor[:-1, :-1] & floor[1:, :-1] & floor[:-1, 1:] & floor[1:, 1:]
    return fits
