"""Random start placement of boxes and agents at every reset.

Boxes go to anchors from which a goal can be reached and that are not
already on a goal (potential in (0, UNREACHABLE)), with footprints that do
not overlap; agents go to distinct free floor cells not covered by a box.
The draw is random sequential adsorption: candidates come in a uniformly
random order and each is accepted when it does not collide with what was
accepted before. Drawing the candidates independently with replacement and
skipping those that collide gives the same distribution (the next accepted
candidate is uniform over the still valid ones either way) and is much
cheaper than a full permutation when the map is far from full, so the core
draws that way first and falls back to permutations for the copies that did
not fill up. Every placement of the right counts can come out; crowded ones
are slightly less likely than under a uniform draw over all valid
placements, which no task here needs.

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
def place_draws(
    walls: np.ndarray,
    box_anchors: np.ndarray,
    floor_cells: np.ndarray,
    box_draws: np.ndarray,
    cell_draws: np.ndarray,
    draw_boxes: bool,
    draw_agents: bool,
    boxes: np.ndarray,
    agents: np.ndarray,
    taken: np.ndarray,
) -> np.ndarray:
    """Place D copies from candidate draws; returns bool [D], True where everything was placed.

    walls bool [H, W]; box_anchors, floor_cells int64 flat indices of the
    candidates; box_draws int64 [D, Lb] and cell_draws int64 [D, La] indices
    into them, in drawing order (repeats allowed: a repeat collides).
    boxes int16 [D, M, 2] and agents int16 [D, N, 2] are outputs, or the fixed
    starts when ``draw_boxes`` / ``draw_agents`` is False. taken bool [H, W]
    must equal walls; it is restored on return.
    """
    width = walls.shape[1]
    n_boxes = boxes.shape[1]
    n_agents = agents.shape[1]
    complete = np.zeros(boxes.shape[0], dtype=np.bool_)
    for d in range(boxes.shape[0]):
        if not draw_agents:  # fixed agents: no box may cover them
            for i in range(n_agents):
                taken[agents[d, i, 0], agents[d, i, 1]] = True
        nb = 0
        if draw_boxes:
            for j in range(box_draws.shape[1]):
                if nb == n_boxes:
                    break
                flat = box_anchors[box_draws[d, j]]
                r = flat // width
                c = flat - r * width
                if taken[r, c] or taken[r, c + 1] or taken[r + 1, c] or taken[r + 1, c + 1]:
                    continue
                boxes[d, nb, 0] = r
                boxes[d, nb, 1] = c
                nb += 1
                taken[r, c] = taken[r, c + 1] = taken[r + 1, c] = taken[r + 1, c + 1] = True
        else:
            for b in range(n_boxes):
                r, c = boxes[d, b, 0], boxes[d, b, 1]
                taken[r, c] = taken[r, c + 1] = taken[r + 1, c] = taken[r + 1, c + 1] = True
            nb = n_boxes
        na = n_agents
        if draw_agents and nb == n_boxes:
            na = 0
            for j in range(cell_draws.shape[1]):
                if na == n_agents:
                    break
                flat = floor_cells[cell_draws[d, j]]
                r = flat // width
                c = flat - r * width
                if taken[r, c]:
                    continue
                agents[d, na, 0] = r
                agents[d, na, 1] = c
                na += 1
                taken[r, c] = True
        complete[d] = nb == n_boxes and na == n_agents
        for b in range(nb):  # restore taken = walls
            r, c = boxes[d, b, 0], boxes[d, b, 1]
            taken[r, c] = taken[r, c + 1] = taken[r + 1, c] = taken[r + 1, c + 1] = False
        if not draw_agents or nb == n_boxes:
            for i in range(na):
                taken[agents[d, i, 0], agents[d, i, 1]] = False
    return complete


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

    @property
    def draws_boxes(self) -> bool:
        return self.layout.boxes is None

    @property
    def draws_agents(self) -> bool:
        return self.layout.agents is None

    def _outputs(self, copies: int) -> tuple[np.ndarray, np.ndarray]:
        layout = self.layout
        boxes = np.empty((copies, layout.n_boxes, 2), dtype=np.int16)
        agents = np.empty((copies, layout.n_agents, 2), dtype=np.int16)
        if layout.boxes is not None:
            boxes[:] = layout.boxes
        if layout.agents is not None:
            agents[:] = layout.agents
        return agents, boxes

    def _place(
        self, box_draws: np.ndarray, cell_draws: np.ndarray, agents: np.ndarray, boxes: np.ndarray
    ) -> np.ndarray:
        return place_draws(
            self.layout.walls, self.box_anchors, self.floor_cells, box_draws, cell_draws,
            self.draws_boxes, self.draws_agents, boxes, agents, self.layout.walls.copy(),
        )

    def sample_many(self, rngs: list[np.random.Generator]) -> tuple[np.ndarray, np.ndarray]:
        """One placement per generator: (agents int16 [D, N, 2], boxes int16 [D, M, 2]).

        Draws with replacement first (cheap), then ``sample`` for the copies
        that did not fill up; the result depends only on each generator.
        """
        layout = self.layout
        agents, boxes = self._outputs(len(rngs))
        n_box_draws = 2 * layout.n_boxes + 8 if self.draws_boxes else 0
        n_cell_draws = 2 * layout.n_agents + 8 if self.draws_agents else 0
        if self.draws_boxes and not len(self.box_anchors):
            raise BoxPushError("more boxes or agents than fit: no anchor of the map lets a box reach a goal")
        box_draws = np.empty((len(rngs), n_box_draws), dtype=np.int64)
        cell_draws = np.empty((len(rngs), n_cell_draws), dtype=np.int64)
        for d, rng in enumerate(rngs):
            if n_box_draws:
                box_draws[d] = rng.integers(0, len(self.box_anchors), size=n_box_draws)
            if n_cell_draws:
                cell_draws[d] = rng.integers(0, len(self.floor_cells), size=n_cell_draws)
        complete = self._place(box_draws, cell_draws, agents, boxes)
        for d in np.flatnonzero(~complete):
            agents[d], boxes[d] = self.sample(rngs[d])
        return agents, boxes

    def sample(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """One placement from uniformly random orders of all candidates: (agents int16 [N, 2], boxes int16 [M, 2])."""
        layout = self.layout
        agents, boxes = self._outputs(1)
        if layout.agents is None:
            free = len(self.floor_cells) - 4 * layout.n_boxes
            if free < layout.n_agents:
                raise BoxPushError(
                    f"more boxes or agents than fit: {layout.n_agents} agents but only {free} free floor cells "
                    f"remain after placing {layout.n_boxes} boxes"
                )
        no_draws = np.empty((1, 0), dtype=np.int64)
        for _ in range(_BOX_ATTEMPTS):
            box_order = rng.permutation(len(self.box_anchors))[None] if self.draws_boxes else no_draws
            cell_order = rng.permutation(len(self.floor_cells))[None] if self.draws_agents else no_draws
            if self._place(box_order, cell_order, agents, boxes)[0]:
                return agents[0], boxes[0]
        raise BoxPushError(
            f"more boxes or agents than fit: {layout.n_boxes} boxes could not be placed without overlap "
            f"on the {len(self.box_anchors)} anchors from which a goal can be reached"
        )


def sample_placement(layout: Layout, potential: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Random start cells: (agents int16 [N, 2], boxes int16 [M, 2] anchors).

    potential: int32 [H, W] of the layout (``box_potential``). Raises
    BoxPushError when the boxes or agents do not fit. To draw many placements
    of one layout, build a ``PlacementSampler`` once instead.
    """
    return PlacementSampler.from_layout(layout, potential).sample(rng)
