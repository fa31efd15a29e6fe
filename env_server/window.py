"""Numba kernel writing every agent's 11x11 observation window (docs/INTERFACES.md, "Observation").

Per agent the kernel copies the window of the static layers (walls with
padding that reads as wall, goals) and reads the 121 cells of the padded
occupancy grid (see ``env_server.kernels``) once: other agents, and the ids
of the boxes whose cells lie in the window, keeping the x nearest by
(Chebyshev distance from the agent to the footprint, box id). The cost is
O(1) per agent, whatever the number of boxes M.
"""

from __future__ import annotations

import numba
import numpy as np

from env_server.constants import UNREACHABLE, WINDOW
from env_server.kernels import BOX_BASE, DC, DR, PAD
from env_server.potential import _fits, _pushers_free


@numba.njit(cache=True)
def best_push_directions(walls: np.ndarray, potential: np.ndarray) -> np.ndarray:
    """int8 [H, W]: direction index k (action - 1) of the best next anchor of a box at each anchor.

    The best next anchor is the neighbour anchor reached by a valid push (the
    box fits there and both pusher cells behind it are floor, as in
    ``env_server.potential``) with the lowest potential, ties by action order;
    -1 where the box is on a goal (potential 0), stuck (``UNREACHABLE``), or
    does not fit.
    """
    h, w = walls.shape
    best = np.full((h, w), -1, dtype=np.int8)
    for r in range(h):
        for c in range(w):
            p = potential[r, c]
            if p == 0 or p >= UNREACHABLE:
                continue
            lowest = p
            for k in range(4):
                dr = DR[k + 1]
                dc = DC[k + 1]
                if _fits(walls, r + dr, c + dc) and _pushers_free(walls, r, c, dr, dc):
                    q = potential[r + dr, c + dc]
                    if q < lowest:
                        lowest = q
                        best[r, c] = k
    return best


@numba.njit(cache=True, inline="always")
def _paint_footprint(flat: np.ndarray, k: int, base: int, r: int, c: int) -> None:
    """Set the cells of a 2x2 footprint with top-left (r, c) in window coordinates, clipped,
    in the channel starting at offset ``base`` of row k of the flat observations."""
    for dr in range(2):
        y = r + dr
        if 0 <= y < WINDOW:
            for dc in range(2):
                x = c + dc
                if 0 <= x < WINDOW:
                    flat[k, base + y * WINDOW + x] = 1


@numba.njit(cache=True)
def observe_batch(
    occ: np.ndarray,
    agent_pos: np.ndarray,
    box_pos: np.ndarray,
    walls_pad: np.ndarray,
    goals_pad: np.ndarray,
    best_dir: np.ndarray,
    grid: np.ndarray,
    box_mask: np.ndarray,
) -> None:
    """Write the observation of every agent of every copy.

    occ int32 [E, Hp, Wp]; agent_pos int16 [E, N, 2]; box_pos int16 [E, M, 2];
    walls_pad, goals_pad uint8 [Hp, Wp] (1 on walls and padding / on goal
    cells); best_dir int8 [H, W] from ``best_push_directions``; outputs grid
    uint8 [E, N, 3 + 2x, 11, 11] (C-contiguous) and box_mask bool [E, N, x].
    """
    n_envs, n = agent_pos.shape[0], agent_pos.shape[1]
    x = box_mask.shape[2]
    area = WINDOW * WINDOW
    flat = grid.reshape(n_envs * n, grid.shape[2] * area)  # one row of C * 121 bytes per agent
    sel_box = np.empty(x + 1, dtype=np.int64)
    sel_key = np.empty(x + 1, dtype=np.int64)
    for e in range(n_envs):
        for i in range(n):
            k = e * n + i
            ar = agent_pos[e, i, 0]
            ac = agent_pos[e, i, 1]
            # The window's top-left in padded coordinates is the agent's map cell.
            n_sel = 0
            for y in range(WINDOW):
                rr = ar + y
                row = y * WINDOW
                lowest = 0
                for xx in range(WINDOW):
                    v = occ[e, rr, ac + xx]
                    flat[k, row + xx] = walls_pad[rr, ac + xx]
                    flat[k, area + row + xx] = 1 if v >= 0 else 0
                    flat[k, 2 * area + row + xx] = goals_pad[rr, ac + xx]
                    lowest = min(lowest, v)
                if lowest > BOX_BASE or x == 0:
                    continue
                for xx in range(WINDOW):
                    v = occ[e, rr, ac + xx]
                    if v > BOX_BASE:
                        continue
                    b = BOX_BASE - v
                    seen = False
                    for s in range(n_sel):
                        if sel_box[s] == b:
                            seen = True
                    if seen:
                        continue
                    br = box_pos[e, b, 0]
                    bc = box_pos[e, b, 1]
                    dist = max(max(br - ar, ar - br - 1), max(bc - ac, ac - bc - 1), 0)
                    key = (np.int64(dist) << 32) | b
                    if n_sel == x and key >= sel_key[x - 1]:
                        continue
                    # insertion into the sorted top-x
                    s = n_sel if n_sel < x else x - 1
                    while s > 0 and sel_key[s - 1] > key:
                        sel_key[s] = sel_key[s - 1]
                        sel_box[s] = sel_box[s - 1]
                        s -= 1
                    sel_key[s] = key
                    sel_box[s] = b
                    if n_sel < x:
                        n_sel += 1
            flat[k, area + PAD * WINDOW + PAD] = 0  # the agent itself
            for q in range(3 * area, flat.shape[1]):
                flat[k, q] = 0
            for s in range(x):
                box_mask[e, i, s] = s < n_sel
            for s in range(n_sel):
                b = sel_box[s]
                br = box_pos[e, b, 0]
                bc = box_pos[e, b, 1]
                wr = br - ar + PAD
                wc = bc - ac + PAD
                _paint_footprint(flat, k, (3 + 2 * s) * area, wr, wc)
                d = best_dir[br, bc]
                if d >= 0:
                    _paint_footprint(flat, k, (4 + 2 * s) * area, wr + DR[d + 1], wc + DC[d + 1])
