"""Random start placement of boxes and agents at every reset.

Boxes go to anchors from which a goal can be reached and that are not
already on a goal (potential in (0, UNREACHABLE)), with footprints that do
not overlap; agents go to distinct free floor cells not covered by a box.
The draw is random sequential adsorption: a uniformly random order of the
candidate anchors (then cells), each accepted when it does not collide with
what was accepted before. Every placement of the right counts can come out;
crowded placements are slightly less likely than under a uniform draw over
all valid placements, which no task here needs.

Fixed starts of the layout (ASCII maps) are kept as they are; only what the
layout leaves open is drawn.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from env_server.constants import UNREACHABLE
from env_server.errors import BoxPushError
from env_server.layout import Layout

_BOX_ATTEMPTS = 8
"""Fresh random orders tried before giving up on fitting every box."""


@numba.njit(cache=True)
def _accept_boxes(order: np.ndarray, width: int, taken: np.ndarray, n_boxes: int, out: np.ndarray) -> int:
    """Accept anchors (flat indices, in ``order``) whose 2x2 footprint is free in ``taken``; returns how many."""
    n = 0
    for flat in order:
        if n == n_boxes:
            break
        r = flat // width
        c = flat - r * width
        if taken[r, c] or taken[r, c + 1] or taken[r + 1, c] or taken[r + 1, c + 1]:
            continue
        taken[r, c] = True
        taken[r, c + 1] = True
        taken[r + 1, c] = True
        taken[r + 1, c + 1] = True
        out[n, 0] = r
        out[n, 1] = c
        n += 1
    return n


@numba.njit(cache=True)
def _accept_agents(order: np.ndarray, width: int, taken: np.ndarray, n_agents: int, out: np.ndarray) -> int:
    """Accept distinct cells (flat indices, in ``order``) not in ``taken``; returns how many."""
    n = 0
    for flat in order:
        if n == n_agents:
            break
        r = flat // width
        c = flat - r * width
        if taken[r, c]:
            continue
        taken[r, c] = True
        out[n, 0] = r
        out[n, 1] = c
        n += 1
    return n


@dataclass(frozen=True, eq=False)
class PlacementSampler:
    """The candidate anchors and cells of one layout, computed once, to draw many placements."""

    layout: Layout
    """The map; its fixed ``agents`` / ``boxes`` (when not None) are returned unchanged."""
    box_anchors: np.ndarray
    """int64 [K] flat indices of anchors a box may start at: potential in (0, UNREACHABLE)."""
    floor_cells: np.ndarray
    """int64 [F] flat indices of floor cells."""

    @classmethod
    def from_layout(cls, layout: Layout, potential: np.ndarray) -> PlacementSampler:
        """potential: int32 [H, W] from ``env_server.potential.box_potential`` of this layout."""
        potential = np.asarray(potential)
        if potential.shape != layout.walls.shape:
            raise BoxPushError(f"potential has shape {potential.shape}, the map is {layout.walls.shape}")
        anchors = np.flatnonzero((potential > 0) & (potential < UNREACHABLE))
        return cls(layout=layout, box_anchors=anchors, floor_cells=np.flatnonzero(~layout.walls))

    def sample(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """One placement: (agents int16 [N, 2], boxes int16 [M, 2])."""
        layout = self.layout
        width = layout.width
        if layout.boxes is not None:
            boxes = layout.boxes.copy()
            taken = layout.walls.copy()
            for r, c in boxes:
                taken[r : r + 2, c : c + 2] = True
        else:
            boxes = np.empty((layout.n_boxes, 2), dtype=np.int16)
            placed = 0
            for _ in range(_BOX_ATTEMPTS):
                taken = layout.walls.copy()
                placed = _accept_boxes(rng.permutation(self.box_anchors), width, taken, layout.n_boxes, boxes)
                if placed == layout.n_boxes:
                    break
            else:
                raise BoxPushError(
                    f"more boxes or agents than fit: only {placed} of {layout.n_boxes} boxes could be placed "
                    f"without overlap on the {len(self.box_anchors)} anchors from which a goal can be reached"
                )
        if layout.agents is not None:
            return layout.agents.copy(), boxes
        free = len(self.floor_cells) - int(taken.sum() - layout.walls.sum())
        if free < layout.n_agents:
            raise BoxPushError(
                f"more boxes or agents than fit: {layout.n_agents} agents but only {free} free floor cells "
                f"remain after placing {layout.n_boxes} boxes"
            )
        agents = np.empty((layout.n_agents, 2), dtype=np.int16)
        _accept_agents(rng.permutation(self.floor_cells), width, taken, layout.n_agents, agents)
        return agents, boxes


def sample_placement(layout: Layout, potential: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Random start cells: (agents int16 [N, 2], boxes int16 [M, 2] anchors).

    potential: int32 [H, W] of the layout (``box_potential``). Raises
    BoxPushError when the boxes or agents do not fit. To draw many placements
    of one layout, build a ``PlacementSampler`` once instead.
    """
    return PlacementSampler.from_layout(layout, potential).sample(rng)
