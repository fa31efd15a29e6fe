"""Whether a map holds a scenario's boxes and agents: a greedy packing of box starts that can reach a goal.

``build_layout`` checks every map it makes with :func:`check_capacity`, so that an override such as
``n_boxes=300`` on a 30x30 map fails with one line instead of a placement that never ends.
"""

from __future__ import annotations

import numba
import numpy as np

from env_server.constants import BOX_SIZE, UNREACHABLE
from env_server.errors import BoxPushError
from env_server.layout import Layout


def check_capacity(layout: Layout, potential: np.ndarray) -> None:
    """Raise BoxPushError unless the map holds ``n_boxes`` boxes that can reach a goal plus ``n_agents`` agents.

    Boxes need non-overlapping start anchors with a finite, non-zero potential
    (zero would be a box already on a goal); the count is a greedy packing in
    reading order, a lower bound on what fits. Agents need that many floor
    cells left outside the boxes. potential: int32 [H, W] from ``box_potential``.
    """
    startable = (potential > 0) & (potential < UNREACHABLE)
    room = greedy_packing(startable)
    if layout.n_boxes > room:
        raise BoxPushError(
            f"more boxes than fit: packing in reading order finds room for {room} non-overlapping boxes "
            f"that can reach a goal, n_boxes={layout.n_boxes}"
        )
    free = int((~layout.walls).sum()) - BOX_SIZE * BOX_SIZE * layout.n_boxes
    if layout.n_agents > free:
        raise BoxPushError(
            f"more agents than fit: {free} floor cells are left beside {layout.n_boxes} boxes, "
            f"n_agents={layout.n_agents}"
        )


@numba.njit(cache=True)
def greedy_packing(startable: np.ndarray) -> int:
    """Boxes placed greedily in reading order on startable anchors without overlap (2x2 footprints)."""
    h, w = startable.shape
    taken = np.zeros((h, w), dtype=np.bool_)
    count = 0
    for r in range(h):
        for c in range(w):
            if not startable[r, c]:
                continue
            # Earlier anchors that overlap (r, c): the row above (c-1..c+1) and (r, c-1).
            if c > 0 and taken[r, c - 1]:
                continue
            if r > 0 and (taken[r - 1, c] or (c > 0 and taken[r - 1, c - 1]) or (c + 1 < w and taken[r - 1, c + 1])):
                continue
            taken[r, c] = True
            count += 1
    return count
