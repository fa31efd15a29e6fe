"""Reach labels: which candidate pairs could push a box together within a few steps (issue 23, docs/PROBE.md).

The counterfactual labels of ``actors.labels`` mark a pair related only once
its coupling has happened (both agents behind one box) or within the
carry-back window before it. A pair that is three steps from a box's two push
cells is not labelled, so the related net learns to group a pair only in the
pushing state itself: too late for the grouping to help it get there. The
reach label marks what could be:

    m(i, j) = min over undelivered boxes b and valid push sides s of b of
              min(max(d_i(p1), d_j(p2)), max(d_i(p2), d_j(p1)))
    reach(i, j) = gamma ** m(i, j) if m(i, j) <= horizon else 0

where p1, p2 are the two pusher cells of side s and d_i is agent i's walking
distance (4-neighbour moves over floor, undelivered box footprints blocking,
other agents ignored since they move). A side is valid when the push it
starts is legal on the static map (the box fits one cell on, both pusher
cells are floor) and brings the box closer to a goal (the potential map
falls): pushing a box away from every goal is not the coupling worth grouping
for. m counts steps to stand together at a side; reaching it at the same
time is what a pair must coordinate, hence the max over the two agents.

``walking_distances`` and ``push_sides`` are numba kernels; ``reach_labels``
is the pure function the probe worker calls. ``tests/actors/test_reach_labels.py``
holds a loop-based reference.
"""

from __future__ import annotations

import numba
import numpy as np

from env_server.grid import DC, DR
from env_server.potential import _fits, _pushers_free
from learner.config import ConfigError

__all__ = ["push_sides", "reach_labels", "reach_steps", "walking_distances"]

_DR = np.array(DR[1:], dtype=np.int64)  # [4] row delta of up, down, left, right
_DC = np.array(DC[1:], dtype=np.int64)  # [4] column delta


@numba.njit(cache=True)
def _blocked_map(walls: np.ndarray, box_pos: np.ndarray, delivered: np.ndarray) -> np.ndarray:
    blocked = walls.copy()
    for b in range(box_pos.shape[0]):
        if delivered[b]:
            continue
        r = box_pos[b, 0]
        c = box_pos[b, 1]
        blocked[r, c] = True
        blocked[r, c + 1] = True
        blocked[r + 1, c] = True
        blocked[r + 1, c + 1] = True
    return blocked


@numba.njit(cache=True)
def _walking_distances(
    walls: np.ndarray, box_pos: np.ndarray, delivered: np.ndarray, agent_pos: np.ndarray, horizon: int
) -> np.ndarray:
    h, w = walls.shape
    blocked = _blocked_map(walls, box_pos, delivered)
    n = agent_pos.shape[0]
    far = horizon + 1
    side = 2 * horizon + 1
    dist = np.full((n, side, side), far, dtype=np.int32)
    queue = np.empty(side * side, dtype=np.int64)
    drs = (-1, 1, 0, 0)
    dcs = (0, 0, -1, 1)
    for i in range(n):
        r0 = agent_pos[i, 0]
        c0 = agent_pos[i, 1]
        dist[i, horizon, horizon] = 0
        head = 0
        tail = 1
        queue[0] = horizon * side + horizon
        while head < tail:
            cell = queue[head]
            head += 1
            lr = cell // side
            lc = cell % side
            d = dist[i, lr, lc]
            if d >= horizon:
                continue  # a cell at distance < horizon has every neighbour inside the window
            for k in range(4):
                rr = lr + drs[k]
                cc = lc + dcs[k]
                r = r0 + rr - horizon
                c = c0 + cc - horizon
                if r < 0 or c < 0 or r >= h or c >= w or blocked[r, c] or dist[i, rr, cc] != far:
                    continue
                dist[i, rr, cc] = d + 1
                queue[tail] = rr * side + cc
                tail += 1
    return dist


def walking_distances(
    walls: np.ndarray, box_pos: np.ndarray, delivered: np.ndarray, agent_pos: np.ndarray, horizon: int
) -> np.ndarray:
    """int32 [N, 2h + 1, 2h + 1]: each agent's walking distance to the cells of its window (h = horizon).

    Entry [i, h + dr, h + dc] is the distance from agent i to the cell (dr, dc) away, ``h + 1`` when
    farther than h (a walk of h steps never leaves the window, so the window is all a label needs and
    the cost per agent does not grow with the map). walls bool [H, W]; box_pos int [M, 2] anchors;
    delivered bool [M] (delivered boxes do not block); agent_pos int [N, 2]. Walls and undelivered box
    footprints block; agents do not.
    """
    if horizon < 0:
        raise ConfigError(f"walking_distances: horizon must be >= 0, got {horizon}")
    return _walking_distances(
        np.ascontiguousarray(walls, dtype=np.bool_), np.ascontiguousarray(box_pos, dtype=np.int64),
        np.ascontiguousarray(delivered, dtype=np.bool_), np.ascontiguousarray(agent_pos, dtype=np.int64),
        int(horizon),
    )


@numba.njit(cache=True)
def _push_sides(
    walls: np.ndarray, potential: np.ndarray, box_pos: np.ndarray, delivered: np.ndarray,
    drs: np.ndarray, dcs: np.ndarray,
) -> np.ndarray:
    out = np.full((box_pos.shape[0] * 4, 4), -1, dtype=np.int64)
    s = 0
    for b in range(box_pos.shape[0]):
        if delivered[b]:
            continue
        r = box_pos[b, 0]
        c = box_pos[b, 1]
        for k in range(4):
            dr = drs[k]
            dc = dcs[k]
            if not (_fits(walls, r + dr, c + dc) and _pushers_free(walls, r, c, dr, dc)):
                continue
            if potential[r + dr, c + dc] >= potential[r, c]:
                continue
            if dr != 0:
                pr = r + 2 if dr < 0 else r - 1
                out[s, 0] = pr
                out[s, 1] = c
                out[s, 2] = pr
                out[s, 3] = c + 1
            else:
                pc = c + 2 if dc < 0 else c - 1
                out[s, 0] = r
                out[s, 1] = pc
                out[s, 2] = r + 1
                out[s, 3] = pc
            s += 1
    return out[:s]


def push_sides(walls: np.ndarray, potential: np.ndarray, box_pos: np.ndarray, delivered: np.ndarray) -> np.ndarray:
    """int64 [S, 4]: (r1, c1, r2, c2), the two pusher cells of every valid goal-ward push side of every
    undelivered box (module docstring); potential int [H, W] from ``env_server.potential.box_potential``."""
    return _push_sides(
        np.ascontiguousarray(walls, dtype=np.bool_), np.ascontiguousarray(potential, dtype=np.int64),
        np.ascontiguousarray(box_pos, dtype=np.int64), np.ascontiguousarray(delivered, dtype=np.bool_), _DR, _DC,
    )


@numba.njit(cache=True)
def _local(dist: np.ndarray, agent_pos: np.ndarray, i: int, r: int, c: int, horizon: int) -> int:
    lr = r - agent_pos[i, 0] + horizon
    lc = c - agent_pos[i, 1] + horizon
    if lr < 0 or lc < 0 or lr > 2 * horizon or lc > 2 * horizon:
        return horizon + 1
    return dist[i, lr, lc]


@numba.njit(cache=True)
def _reach_steps(
    dist: np.ndarray, agent_pos: np.ndarray, sides: np.ndarray, pairs: np.ndarray, horizon: int
) -> np.ndarray:
    out = np.full(pairs.shape[0], horizon + 1, dtype=np.int64)
    for p in range(pairs.shape[0]):
        i = pairs[p, 0]
        j = pairs[p, 1]
        best = horizon + 1
        for s in range(sides.shape[0]):
            r1 = sides[s, 0]
            c1 = sides[s, 1]
            r2 = sides[s, 2]
            c2 = sides[s, 3]
            if abs(r1 - agent_pos[i, 0]) + abs(c1 - agent_pos[i, 1]) > horizon + 1:
                continue  # both pusher cells of the side are beyond agent i's reach
            straight = max(_local(dist, agent_pos, i, r1, c1, horizon), _local(dist, agent_pos, j, r2, c2, horizon))
            crossed = max(_local(dist, agent_pos, i, r2, c2, horizon), _local(dist, agent_pos, j, r1, c1, horizon))
            best = min(best, straight, crossed)
        out[p] = best
    return out


def reach_steps(
    dist: np.ndarray, agent_pos: np.ndarray, sides: np.ndarray, pairs: np.ndarray, horizon: int
) -> np.ndarray:
    """int64 [P]: m(i, j), the steps until the pair could stand at one push side together, ``horizon + 1``
    when beyond the horizon (or when no side exists).

    dist int [N, 2h + 1, 2h + 1] (``walking_distances`` with this horizon), agent_pos int [N, 2], sides int
    [S, 4] (``push_sides``), pairs int [P, 2]. A loop over pairs and sides (sides beyond agent i's reach
    skipped): no [P, S] matrix, which at 1000 agents would be millions of entries.
    """
    pairs = np.ascontiguousarray(np.asarray(pairs, dtype=np.int64).reshape(-1, 2))
    return _reach_steps(
        np.ascontiguousarray(dist, dtype=np.int32), np.ascontiguousarray(agent_pos, dtype=np.int64),
        np.ascontiguousarray(sides, dtype=np.int64).reshape(-1, 4), pairs, int(horizon),
    )


def reach_labels(
    walls: np.ndarray,
    potential: np.ndarray,
    agent_pos: np.ndarray,
    box_pos: np.ndarray,
    delivered: np.ndarray,
    pairs: np.ndarray,
    horizon: int,
    gamma: float,
) -> np.ndarray:
    """float32 [P]: gamma ** m(i, j) for the pairs [P, 2] with m <= horizon, 0 for the others (module docstring)."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    if horizon <= 0 or pairs.shape[0] == 0:
        return np.zeros(pairs.shape[0], dtype=np.float32)
    dist = walking_distances(walls, box_pos, delivered, agent_pos, horizon)
    m = reach_steps(dist, agent_pos, push_sides(walls, potential, box_pos, delivered), pairs, horizon)
    out = np.where(m <= horizon, np.float32(gamma) ** np.minimum(m, horizon).astype(np.float32), 0.0)
    return out.astype(np.float32)
