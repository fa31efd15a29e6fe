"""Potential-based reward shaping towards the push cells of the boxes (training harness only).

Ng, Harada & Russell (1999): adding F = gamma * Phi(s') - Phi(s) to every reward leaves the optimal
policies unchanged. Here

    Phi(s) = -coef * sum_b cost_b(s)

(plus, with ``explore.shaping_box_weight`` = kappa > 0, kappa times the pushes each box still needs:
``+ kappa * sum_b pushes_b(s)`` inside the sum, so that a push towards the goal that moves the push cells
away, as every change of direction does, is not paid for with a drop of Phi), where, for each undelivered
box b in anchor order, cost_b is the smallest d(i, p1_b) + d(j, p2_b) over two
distinct agents i, j not yet taken by an earlier box, p1_b and p2_b being the two cells behind the box for
its best push direction (the neighbour anchor of lowest potential, ``best_push_directions``), and d the
walking distance around walls and boxes (breadth-first search), capped at ``cap``. The cap keeps the cost
local (an agent farther than ``cap`` from every push cell contributes the constant ``cap``, whatever it
does) and the search bounded: O(M cap^2) per copy, whatever the map's size. A delivered box, or one that
cannot be pushed towards a goal, costs 0.

The shaping belongs to the rollout side (every algorithm gets the same); evaluation never uses it, and the
episode statistics the service reports are the environment's own rewards.
"""

from __future__ import annotations

import numba
import numpy as np

from env_server.constants import UNREACHABLE


@numba.njit(cache=True)
def _bounded_bfs(
    blocked: np.ndarray, r0: int, c0: int, cap: int, dist: np.ndarray, queue_r: np.ndarray, queue_c: np.ndarray
) -> int:
    """Distances from (r0, c0) over cells not ``blocked``, written into ``dist`` (cap = unreached) up to cap - 1.

    Returns the number of cells visited; ``queue_r/queue_c[:visited]`` lists them (to reset ``dist``).
    """
    h, w = blocked.shape
    if r0 < 0 or r0 >= h or c0 < 0 or c0 >= w or blocked[r0, c0]:
        return 0
    head, tail = 0, 1
    queue_r[0], queue_c[0] = r0, c0
    dist[r0, c0] = 0
    while head < tail:
        r, c = queue_r[head], queue_c[head]
        head += 1
        d = dist[r, c] + 1
        if d >= cap:
            continue
        for k in range(4):
            rr = r + (-1 if k == 0 else 1 if k == 1 else 0)
            cc = c + (-1 if k == 2 else 1 if k == 3 else 0)
            if 0 <= rr < h and 0 <= cc < w and not blocked[rr, cc] and dist[rr, cc] > d:
                dist[rr, cc] = d
                queue_r[tail], queue_c[tail] = rr, cc
                tail += 1
    return tail


@numba.njit(cache=True)
def push_cells(r: int, c: int, k: int) -> tuple[int, int, int, int]:
    """The two cells behind a box at anchor (r, c) for a push in direction k (action k + 1: up, down, left, right)."""
    if k == 0:  # up: pushers below the box
        return r + 2, c, r + 2, c + 1
    if k == 1:  # down: pushers above
        return r - 1, c, r - 1, c + 1
    if k == 2:  # left: pushers to the right
        return r, c + 2, r + 1, c + 2
    return r, c - 1, r + 1, c - 1  # right: pushers to the left


@numba.njit(cache=True)
def _mark_boxes(blocked: np.ndarray, box_pos: np.ndarray, delivered: np.ndarray, value: bool) -> None:
    """Set the footprints of the undelivered boxes of one copy (box_pos [M, 2], delivered [M]) to ``value``."""
    for b in range(box_pos.shape[0]):
        if not delivered[b]:
            r, c = box_pos[b, 0], box_pos[b, 1]
            blocked[r, c] = blocked[r, c + 1] = blocked[r + 1, c] = blocked[r + 1, c + 1] = value


@numba.njit(cache=True)
def _agent_distances(
    blocked: np.ndarray, r0: int, c0: int, cap: int, agent_pos: np.ndarray, used: np.ndarray,
    dist: np.ndarray, queue_r: np.ndarray, queue_c: np.ndarray,
) -> np.ndarray:
    """int32 [N]: capped walking distance of each agent not ``used`` to (r0, c0) (cap for the used ones);
    ``dist`` is all ``cap`` before and after."""
    visited = _bounded_bfs(blocked, r0, c0, cap, dist, queue_r, queue_c)
    out = np.full(agent_pos.shape[0], cap, dtype=np.int32)
    for i in range(agent_pos.shape[0]):
        if not used[i]:
            out[i] = dist[agent_pos[i, 0], agent_pos[i, 1]]
    for q in range(visited):
        dist[queue_r[q], queue_c[q]] = cap
    return out


@numba.njit(cache=True)
def push_cell_costs(
    walls: np.ndarray,
    best_dir: np.ndarray,
    agent_pos: np.ndarray,
    box_pos: np.ndarray,
    delivered: np.ndarray,
    cap: int,
) -> np.ndarray:
    """cost [E] = sum_b cost_b of the module docstring, for E copies.

    walls bool [H, W]; best_dir int8 [H, W]; agent_pos int [E, N, 2]; box_pos int [E, M, 2];
    delivered bool [E, M].
    """
    n_envs, n_agents = agent_pos.shape[0], agent_pos.shape[1]
    h, w = walls.shape
    blocked = walls.copy()  # box cells are never walls: marking and unmarking them restores ``walls``
    dist = np.full((h, w), cap, dtype=np.int32)
    queue_r = np.empty(h * w, dtype=np.int32)
    queue_c = np.empty(h * w, dtype=np.int32)
    used = np.zeros(n_agents, dtype=np.bool_)
    out = np.zeros(n_envs, dtype=np.float32)
    for e in range(n_envs):
        _mark_boxes(blocked, box_pos[e], delivered[e], True)
        used[:] = False
        total = 0.0
        for b in range(box_pos.shape[1]):
            r, c = box_pos[e, b, 0], box_pos[e, b, 1]
            k = -1 if delivered[e, b] else best_dir[r, c]
            if k < 0:
                continue
            r1, c1, r2, c2 = push_cells(r, c, k)
            a1 = _agent_distances(blocked, r1, c1, cap, agent_pos[e], used, dist, queue_r, queue_c)
            a2 = _agent_distances(blocked, r2, c2, cap, agent_pos[e], used, dist, queue_r, queue_c)
            # best i != j of a1[i] + a2[j] among the agents still free
            best, best_i, best_j = 2 * cap, -1, -1
            for i in range(n_agents):
                if used[i]:
                    continue
                for j in range(n_agents):
                    if j == i or used[j]:
                        continue
                    if a1[i] + a2[j] < best:
                        best, best_i, best_j = a1[i] + a2[j], i, j
            if best_i >= 0:
                used[best_i] = True
                used[best_j] = True
            total += best
        out[e] = total
        _mark_boxes(blocked, box_pos[e], delivered[e], False)
    return out


class PushCellShaping:
    """Phi(s) of the module docstring for one map; ``potential`` takes E copies at once."""

    def __init__(self, walls: np.ndarray, best_dir: np.ndarray, coef: float, cap: int = 10,
                 box_weight: float = 0.0, box_potential: np.ndarray | None = None) -> None:
        """walls bool [H, W]; best_dir int8 [H, W], the map's ``BoxPushCore.best_push_dir``; ``box_weight``:
        the cells of walking one push of a box is worth, with ``box_potential`` int [H, W] (the map's
        ``BoxPushCore.potential``, needed when ``box_weight`` > 0)."""
        self.walls = np.ascontiguousarray(walls, dtype=np.bool_)
        self.best_dir = best_dir
        self.coef = float(coef)
        self.cap = int(cap)
        self.box_weight = float(box_weight)
        if self.box_weight > 0:
            if box_potential is None:
                raise ValueError("box_weight > 0 needs the map's box potential")
            finite = box_potential[box_potential < UNREACHABLE]
            # A box pushed where it can no longer reach a goal counts one push more than the farthest
            # anchor that can: worse than any live position, and Phi stays bounded.
            self.dead_pushes = int(finite.max()) + 1 if finite.size else 1

    def potential(self, agent_pos: np.ndarray, box_pos: np.ndarray, delivered: np.ndarray,
                  pushes_left: np.ndarray | None = None) -> np.ndarray:
        """float32 [E]: Phi of E states (agent_pos [E, N, 2], box_pos [E, M, 2], delivered [E, M], and with a
        box weight pushes_left int [E, M], ``GlobalState.potential``: 0 once delivered)."""
        costs = push_cell_costs(self.walls, self.best_dir, agent_pos, box_pos, delivered, self.cap).astype(np.float64)
        if self.box_weight > 0:
            if pushes_left is None:
                raise ValueError("box_weight > 0 needs each box's pushes left")
            pushes = np.where(pushes_left >= UNREACHABLE, self.dead_pushes, pushes_left)
            costs += self.box_weight * pushes.sum(axis=1)
        return (-self.coef * costs).astype(np.float32)
