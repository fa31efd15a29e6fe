"""The static part of a box-pushing map: walls, goals and (optionally) fixed starts."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from env_server.constants import BOX_SIZE
from env_server.errors import BoxPushError


@dataclass(frozen=True, eq=False)
class Layout:
    """A map of the box-pushing world; shared by every copy of a vectorized core.

    Arrays are owned by the layout and must not be written to.
    """

    walls: np.ndarray
    """bool [H, W]; True = wall. The border is always wall."""
    goals: np.ndarray
    """int16 [G, 2]: goal cells (row, col). A box is delivered when its footprint covers one."""
    n_agents: int
    """Number of agents N."""
    n_boxes: int
    """Number of boxes M."""
    agents: np.ndarray | None = None
    """int16 [N, 2] fixed start cells (ASCII maps); None = sampled at every reset."""
    boxes: np.ndarray | None = None
    """int16 [M, 2] fixed box anchors (top-left cells); None = sampled at every reset."""

    def __post_init__(self) -> None:
        walls = np.ascontiguousarray(self.walls, dtype=bool)
        if walls.ndim != 2 or min(walls.shape) < BOX_SIZE + 2:
            raise BoxPushError(f"map must be a 2-D grid of at least 4x4 cells, got shape {walls.shape}")
        if not (walls[0].all() and walls[-1].all() and walls[:, 0].all() and walls[:, -1].all()):
            raise BoxPushError("the map border must be wall on every side")
        goals = np.ascontiguousarray(self.goals, dtype=np.int16).reshape(-1, 2)
        if len(goals) == 0:
            raise BoxPushError("the map has no goal cell")
        if walls[goals[:, 0], goals[:, 1]].any():
            raise BoxPushError("a goal cell lies on a wall")
        if self.n_agents < 1 or self.n_boxes < 1:
            raise BoxPushError(f"need at least one agent and one box, got {self.n_agents} agents, {self.n_boxes} boxes")
        object.__setattr__(self, "walls", walls)
        object.__setattr__(self, "goals", goals)
        for name, count in (("agents", self.n_agents), ("boxes", self.n_boxes)):
            value = getattr(self, name)
            if value is None:
                continue
            arr = np.ascontiguousarray(value, dtype=np.int16).reshape(-1, 2)
            if len(arr) != count:
                raise BoxPushError(f"layout gives {len(arr)} fixed {name} but n_{name}={count}")
            object.__setattr__(self, name, arr)
        for arr in (self.walls, self.goals, self.agents, self.boxes):
            if arr is not None:
                arr.setflags(write=False)

    @property
    def height(self) -> int:
        return int(self.walls.shape[0])

    @property
    def width(self) -> int:
        return int(self.walls.shape[1])

    @property
    def fixed_starts(self) -> bool:
        """True when agents and boxes start at the same cells in every episode."""
        return self.agents is not None and self.boxes is not None

    @property
    def goal_mask(self) -> np.ndarray:
        """bool [H, W]: True on goal cells."""
        mask = np.zeros(self.walls.shape, dtype=bool)
        mask[self.goals[:, 0], self.goals[:, 1]] = True
        return mask
