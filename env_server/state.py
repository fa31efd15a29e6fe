"""The records the vectorized core hands out: observations, global state, snapshots, step results.

Shapes follow the project convention: E environment copies, N agents, M
boxes, x box slots per observation, B a flattened batch of branches. Every
array in these records is owned by the record (a copy, never a view of the
core's live arrays) unless a docstring says otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Observation:
    """Every agent's 11x11 window of every copy (contract in docs/INTERFACES.md)."""

    grid: np.ndarray
    """uint8 [E, N, C, 11, 11], C = 3 + 2x: walls, other agents, goals, then for each box slot
    the box's footprint and its best next anchor's footprint."""
    box_mask: np.ndarray
    """bool [E, N, x]: True where box slot j holds a real box."""


@dataclass(frozen=True)
class GlobalState:
    """The global state S as entity sets: S_agent (positions, last actions) and S_env (boxes)."""

    agent_pos: np.ndarray
    """int16 [E, N, 2] agent cells (row, col)."""
    last_action: np.ndarray
    """int8 [E, N] action of the previous step (0 right after a reset)."""
    box_pos: np.ndarray
    """int16 [E, M, 2] box anchors (top-left cells); the last position once delivered."""
    delivered: np.ndarray
    """bool [E, M] True once a box has been delivered (and removed from the map)."""
    potential: np.ndarray
    """int32 [E, M] pushes each box still needs to reach a goal (0 once delivered)."""
    height: int
    """Map height H."""
    width: int
    """Map width W."""


@dataclass(frozen=True)
class EnvState:
    """The dynamic state of one copy: what ``snapshot`` returns and ``restore``/``branch`` take."""

    agent_pos: np.ndarray
    """int16 [N, 2] agent cells (row, col)."""
    box_pos: np.ndarray
    """int16 [M, 2] box anchors."""
    delivered: np.ndarray
    """bool [M] delivered flags."""
    last_action: np.ndarray
    """int8 [N] action of the previous step."""
    t: int
    """Steps taken in the current episode."""


@dataclass(frozen=True)
class StepResult:
    """What one ``step`` of E copies returns; read before any auto-reset of the finished copies."""

    reward: np.ndarray
    """float32 [E] team reward of this step (the same for every agent)."""
    terminated: np.ndarray
    """bool [E] every box delivered."""
    truncated: np.ndarray
    """bool [E] the step limit was reached."""
    success: np.ndarray
    """bool [E] every box delivered (the info key ``success``)."""
    reach_rate: np.ndarray
    """float32 [E] delivered boxes / all boxes (the info key ``reach_rate``)."""
    steps: np.ndarray
    """int32 [E] steps taken in the episode, this one included (the info key ``steps``)."""


@dataclass(frozen=True)
class BranchResult:
    """Next states of B branches of one state, each under its own joint action."""

    agent_pos: np.ndarray
    """int16 [B, N, 2] agent cells after the step."""
    box_pos: np.ndarray
    """int16 [B, M, 2] box anchors after the step."""
    delivered: np.ndarray
    """bool [B, M] delivered flags after the step."""
    reward: np.ndarray
    """float32 [B] team reward of the step."""
