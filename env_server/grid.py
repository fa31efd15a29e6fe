"""The occupancy grid of a copy: its encoding, and writing or erasing entities on it.

Each copy keeps one occupancy grid, int32 [H + 2*PAD, W + 2*PAD]: the map
padded by PAD = 5 cells of wall on every side, so that an 11x11 window around
any agent can be read without bounds checks. A cell holds

- ``WALL`` (-2) for walls and padding, ``EMPTY`` (-1) for free floor,
- ``i`` (>= 0) for agent i,
- ``BOX_BASE - b`` (<= -3) for every cell of undelivered box b.

Two uint8 grids of the same shape mirror it for the observation kernel,
``agent_cells`` (1 where an agent stands) and ``box_cells`` (1 on every cell
of an undelivered box): a window row of them is an 11-byte copy, where
deriving it from the int32 codes costs a compare per cell.

Positions (agent cells, box anchors) are int16 map coordinates; the grids
are indexed at position + PAD and updated incrementally (``env_server.kernels``),
so a step never touches all H*W cells. The kernels here rebuild a copy in
O(N + M) at a reset, a restore or a branch; ``Grids`` holds the three grids
of K copies.
"""

from __future__ import annotations

import numba
import numpy as np

from env_server.constants import WINDOW

PAD = WINDOW // 2
"""Wall padding around the map in the occupancy grid."""
EMPTY = -1
"""Occupancy code of free floor."""
WALL = -2
"""Occupancy code of walls and padding."""
BOX_BASE = -3
"""Box b is stored as BOX_BASE - b."""

DR = (0, -1, 1, 0, 0)
"""Row delta of each action (0 stay, 1 up, 2 down, 3 left, 4 right)."""
DC = (0, 0, 0, -1, 1)
"""Column delta of each action."""


class Grids:
    """Occupancy grids of K copies: int32 codes [K, Hp, Wp] and their uint8 mirrors, entity-free when made."""

    def __init__(self, empty: np.ndarray, copies: int) -> None:
        self.occ = np.broadcast_to(empty, (copies, *empty.shape)).copy()  # int32 [K, Hp, Wp]
        self.agent_cells = np.zeros(self.occ.shape, dtype=np.uint8)  # [K, Hp, Wp] 1 where an agent stands
        self.box_cells = np.zeros(self.occ.shape, dtype=np.uint8)  # [K, Hp, Wp] 1 on undelivered box cells

    @property
    def args(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(occ, agent_cells, box_cells): the leading arguments of the kernels that write entities."""
        return self.occ, self.agent_cells, self.box_cells


def empty_grid(walls: np.ndarray) -> np.ndarray:
    """int32 [H + 2 PAD, W + 2 PAD]: the entity-free occupancy grid of a map (walls bool [H, W])."""
    h, w = walls.shape
    out = np.full((h + 2 * PAD, w + 2 * PAD), WALL, dtype=np.int32)
    out[PAD : PAD + h, PAD : PAD + w][~walls] = EMPTY
    return out

@numba.njit(cache=True, inline="always")
def set_box(occ: np.ndarray, box_cells: np.ndarray, eo: int, r: int, c: int, code: int) -> None:
    """Write ``code`` on the 2x2 footprint with padded top-left (r, c), and mirror it in box_cells."""
    present = 1 if code <= BOX_BASE else 0
    occ[eo, r, c] = code
    occ[eo, r, c + 1] = code
    occ[eo, r + 1, c] = code
    occ[eo, r + 1, c + 1] = code
    box_cells[eo, r, c] = present
    box_cells[eo, r, c + 1] = present
    box_cells[eo, r + 1, c] = present
    box_cells[eo, r + 1, c + 1] = present


@numba.njit(cache=True, inline="always")
def set_agent(occ: np.ndarray, agent_cells: np.ndarray, eo: int, r: int, c: int, code: int) -> None:
    """Write ``code`` (an agent id or EMPTY) on padded cell (r, c), and mirror it in agent_cells."""
    occ[eo, r, c] = code
    agent_cells[eo, r, c] = 1 if code >= 0 else 0


@numba.njit(cache=True)
def write_entities(
    occ: np.ndarray, agent_cells: np.ndarray, box_cells: np.ndarray, eo: int,
    apos: np.ndarray, bpos: np.ndarray, delivered: np.ndarray,
) -> int:
    """Write agents apos int16 [N, 2] and undelivered boxes bpos int16 [M, 2] onto
    grid ``occ[eo]`` (and its mirrors), which holds no entities.

    Returns -1, or the first entity that would land off the floor or on
    another entity (agent i as i, box b as N + b); then the grid is left as it was.
    """
    n = apos.shape[0]
    hp = occ.shape[1]
    wp = occ.shape[2]
    bad = -1
    nb = 0
    for b in range(bpos.shape[0]):
        if delivered[b]:
            continue
        r = bpos[b, 0] + PAD
        c = bpos[b, 1] + PAD
        if r < PAD or c < PAD or r + 2 > hp - PAD or c + 2 > wp - PAD or (
            occ[eo, r, c] != EMPTY or occ[eo, r, c + 1] != EMPTY
            or occ[eo, r + 1, c] != EMPTY or occ[eo, r + 1, c + 1] != EMPTY
        ):
            bad = n + b
            break
        set_box(occ, box_cells, eo, r, c, BOX_BASE - b)
        nb = b + 1
    na = 0
    if bad < 0:
        for i in range(n):
            r = apos[i, 0] + PAD
            c = apos[i, 1] + PAD
            if r < PAD or c < PAD or r >= hp - PAD or c >= wp - PAD or occ[eo, r, c] != EMPTY:
                bad = i
                break
            set_agent(occ, agent_cells, eo, r, c, i)
            na = i + 1
    if bad >= 0:  # undo what was written
        for i in range(na):
            set_agent(occ, agent_cells, eo, apos[i, 0] + PAD, apos[i, 1] + PAD, EMPTY)
        for b in range(nb):
            if not delivered[b]:
                set_box(occ, box_cells, eo, bpos[b, 0] + PAD, bpos[b, 1] + PAD, EMPTY)
    return bad


@numba.njit(cache=True)
def erase_entities(
    occ: np.ndarray, agent_cells: np.ndarray, box_cells: np.ndarray, eo: int,
    apos: np.ndarray, bpos: np.ndarray, delivered: np.ndarray,
) -> None:
    """Turn the cells of agents apos [N, 2] and undelivered boxes bpos [M, 2] on grid
    ``occ[eo]`` (and its mirrors) back into free floor."""
    for i in range(apos.shape[0]):
        set_agent(occ, agent_cells, eo, apos[i, 0] + PAD, apos[i, 1] + PAD, EMPTY)
    for b in range(bpos.shape[0]):
        if not delivered[b]:
            set_box(occ, box_cells, eo, bpos[b, 0] + PAD, bpos[b, 1] + PAD, EMPTY)


@numba.njit(cache=True)
def replace_copies(
    occ: np.ndarray,
    agent_cells: np.ndarray,
    box_cells: np.ndarray,
    ids: np.ndarray,
    populated: np.ndarray,
    agent_pos: np.ndarray,
    box_pos: np.ndarray,
    delivered: np.ndarray,
    new_agents: np.ndarray,
    new_boxes: np.ndarray,
) -> tuple[int, int]:
    """Start copies ids int64 [D] afresh: erase their entities (where populated bool [E]),
    write new_agents int16 [D, N, 2] and new_boxes int16 [D, M, 2] (none delivered).

    Returns (-1, -1), or (k, entity) for the first copy ids[k] whose new state
    does not fit (``write_entities``' code); that copy is left empty.
    """
    for k in range(ids.shape[0]):
        e = ids[k]
        if populated[e]:
            erase_entities(occ, agent_cells, box_cells, e, agent_pos[e], box_pos[e], delivered[e])
            populated[e] = False
        for b in range(new_boxes.shape[1]):
            delivered[e, b] = False
            box_pos[e, b, 0] = new_boxes[k, b, 0]
            box_pos[e, b, 1] = new_boxes[k, b, 1]
        for i in range(new_agents.shape[1]):
            agent_pos[e, i, 0] = new_agents[k, i, 0]
            agent_pos[e, i, 1] = new_agents[k, i, 1]
        bad = write_entities(occ, agent_cells, box_cells, e, agent_pos[e], box_pos[e], delivered[e])
        if bad >= 0:
            return k, bad
        populated[e] = True
    return -1, -1


@numba.njit(cache=True)
def load_branches(
    occ: np.ndarray,
    agent_cells: np.ndarray,
    box_cells: np.ndarray,
    apos0: np.ndarray,
    bpos0: np.ndarray,
    delivered0: np.ndarray,
    e0: int,
    e1: int,
    out_apos: np.ndarray,
    out_bpos: np.ndarray,
    out_delivered: np.ndarray,
) -> None:
    """Start branches e in [e0, e1) from one state (apos0 [N, 2], bpos0 [M, 2], delivered0 [M]):
    copy it to out_* [B, ...] at index e and write it on the entity-free grid occ[e - e0]."""
    for e in range(e0, e1):
        for i in range(apos0.shape[0]):
            out_apos[e, i, 0] = apos0[i, 0]
            out_apos[e, i, 1] = apos0[i, 1]
        for b in range(bpos0.shape[0]):
            out_bpos[e, b, 0] = bpos0[b, 0]
            out_bpos[e, b, 1] = bpos0[b, 1]
            out_delivered[e, b] = delivered0[b]
        write_entities(occ, agent_cells, box_cells, e - e0, apos0, bpos0, delivered0)


@numba.njit(cache=True)
def unload_branches(occ: np.ndarray, agent_cells: np.ndarray, box_cells: np.ndarray, e0: int, e1: int,
                    out_apos: np.ndarray, out_bpos: np.ndarray, out_delivered: np.ndarray) -> None:
    """Erase branches e in [e0, e1) (their states after the step) from the grids occ[e - e0]."""
    for e in range(e0, e1):
        erase_entities(occ, agent_cells, box_cells, e - e0, out_apos[e], out_bpos[e], out_delivered[e])
