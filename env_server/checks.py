"""Input checks of the world's entry points: one place, one-line ``BoxPushError`` messages.

``BoxPushCore`` (step, restore) and ``env_server.branching`` (branch,
counterfactuals, effect sets) validate what they are given here, before any
kernel sees it: a kernel trusts its dtypes and ranges, and a bad value would
otherwise wrap (int8 casts) or corrupt an occupancy grid.
"""

from __future__ import annotations

import numpy as np

from env_server import kernels
from env_server.constants import NUM_ACTIONS
from env_server.errors import BoxPushError
from env_server.state import EnvState

__all__ = ["check_actions", "check_int", "check_pairs", "check_state", "describe_bad_entity"]


def check_int(name: str, value: object, minimum: int) -> int:
    """``value`` as an int when it is an integer (not a bool) >= minimum."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise BoxPushError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def check_actions(actions: object, shape: tuple[int, ...]) -> np.ndarray:
    """Validated C-contiguous int8 actions of the given shape."""
    if (
        type(actions) is np.ndarray and actions.dtype == np.int8 and actions.shape == shape
        and actions.flags.c_contiguous
    ):  # the hot path of every step: only the range check, in numba
        flat_bad = kernels.first_bad_action(actions.reshape(-1))
        if flat_bad >= 0:
            _bad_action(actions, np.unravel_index(flat_bad, shape))
        return actions
    arr = np.asarray(actions)
    if arr.shape != shape:
        raise BoxPushError(f"actions must have shape {shape}, got {arr.shape}")
    if arr.dtype == np.bool_ or not np.issubdtype(arr.dtype, np.integer):
        raise BoxPushError(f"actions must be integers in 0..{NUM_ACTIONS - 1}, got dtype {arr.dtype}")
    if arr.dtype != np.int8:
        # range check before the cast, which would wrap values such as 256 to 0
        if arr.size and (arr.min() < 0 or arr.max() >= NUM_ACTIONS):
            _bad_action(arr, tuple(np.argwhere((arr < 0) | (arr >= NUM_ACTIONS))[0]))
        arr = arr.astype(np.int8)
    else:
        arr = np.ascontiguousarray(arr)
        flat_bad = kernels.first_bad_action(arr.reshape(-1))
        if flat_bad >= 0:
            _bad_action(arr, np.unravel_index(flat_bad, shape))
    return np.ascontiguousarray(arr)


def _bad_action(arr: np.ndarray, index: tuple[np.intp, ...]) -> None:
    where = tuple(int(i) for i in index)
    raise BoxPushError(f"action {arr[index]} at index {where} is out of range 0..{NUM_ACTIONS - 1}")


def check_state(state: EnvState, n_agents: int, n_boxes: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(agent_pos int16 [N, 2], box_pos int16 [M, 2], delivered bool [M], last_action int8 [N]) of ``state``,
    C-contiguous; shapes and value ranges checked (whether the entities fit the map is the grid's check)."""
    if not isinstance(state, EnvState):
        raise BoxPushError(f"state must be an EnvState (from snapshot), got {type(state).__name__}")
    n, m = n_agents, n_boxes
    fields = (("agent_pos", (n, 2), np.int16), ("box_pos", (m, 2), np.int16),
              ("delivered", (m,), np.bool_), ("last_action", (n,), np.int8))
    arrays = []
    for name, shape, dtype in fields:
        arr = np.asarray(getattr(state, name))
        if arr.shape != shape:
            raise BoxPushError(f"state.{name} must have shape {shape}, got {arr.shape}")
        cast = np.ascontiguousarray(arr, dtype=dtype)
        if not np.array_equal(cast, arr):
            raise BoxPushError(f"state.{name} holds values that do not fit {np.dtype(dtype).name}")
        arrays.append(cast)
    return arrays[0], arrays[1], arrays[2], arrays[3]


def check_pairs(pairs: np.ndarray, n_agents: int) -> np.ndarray:
    """C-contiguous int64 [P, 2] pairs of two different agents in 0..N-1."""
    p = np.asarray(pairs)
    integer = p.dtype != np.bool_ and np.issubdtype(p.dtype, np.integer)
    if p.ndim != 2 or p.shape[1] != 2 or (p.size and not integer):
        raise BoxPushError(f"pairs must be integers of shape (P, 2), got {p.dtype} {p.shape}")
    p = np.ascontiguousarray(p, dtype=np.int64)
    if p.size and (p.min() < 0 or p.max() >= n_agents):
        raise BoxPushError(f"pairs hold agent indices outside 0..{n_agents - 1}")
    if np.any(p[:, 0] == p[:, 1]):
        raise BoxPushError("pairs must join two different agents")
    return p


def describe_bad_entity(bad: int, agents: np.ndarray, boxes: np.ndarray) -> str:
    """The message for ``grid.write_entities``' code ``bad`` (agent i as i, box b as N + b)."""
    n = agents.shape[0]
    if bad < n:
        r, c = agents[bad]
        return f"agent {bad} at (row {r}, column {c}) is off the floor or overlaps another agent or a box"
    b = bad - n
    r, c = boxes[b]
    return f"box {b} at anchor (row {r}, column {c}) is off the floor or overlaps another box"
