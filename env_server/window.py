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
from numba import uintp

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
    # Flat views and unsigned offsets: numba skips the negative-index check
    # for unsigned indices, which lets LLVM turn the row loops into plain
    # copies. Every offset below is uintp: one signed operand would make numba
    # widen the arithmetic and lose that.
    n_envs, n = agent_pos.shape[0], agent_pos.shape[1]
    x = box_mask.shape[2]
    w = uintp(WINDOW)
    area = uintp(WINDOW * WINDOW)
    area2 = uintp(2 * WINDOW * WINDOW)
    area3 = uintp(3 * WINDOW * WINDOW)
    centre = uintp(WINDOW * WINDOW + PAD * WINDOW + PAD)
    per_agent = uintp(grid.shape[2]) * area
    g = grid.reshape(-1)
    occ_flat = occ.reshape(-1)
    walls_flat = walls_pad.reshape(-1)
    goals_flat = goals_pad.reshape(-1)
    wp = uintp(occ.shape[2])
    plane = uintp(occ.shape[1]) * wp
    sel_box = np.empty(x + 1, dtype=np.int64)
    sel_key = np.empty(x + 1, dtype=np.int64)
    for e in range(n_envs):
        for i in range(n):
            base = (uintp(e) * uintp(n) + uintp(i)) * per_agent
            ar = agent_pos[e, i, 0]
            ac = agent_pos[e, i, 1]
            # The window's top-left in padded coordinates is the agent's map cell.
            n_sel = 0
            for y in range(w):
                src = (uintp(ar) + y) * wp + uintp(ac)
                src_occ = uintp(e) * plane + src
                dst = base + y * w
                lowest = 0
                # three separate row loops: plain copies LLVM can widen, then the agents
                for xx in range(w):
                    g[dst + xx] = walls_flat[src + xx]
                for xx in range(w):
                    g[dst + area2 + xx] = goals_flat[src + xx]
                for xx in range(w):
                    v = occ_flat[src_occ + xx]
                    g[dst + area + xx] = v >= 0
                    lowest = min(lowest, v)
                if lowest > BOX_BASE or x == 0:
                    continue
                for xx in range(w):
                    v = occ_flat[src_occ + xx]
                    if v > BOX_BASE:
                        continue
                    b = BOX_BASE - v
                    seen = False
                    for s in range(n_sel):
                        seen = seen or sel_box[s] == b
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
            g[base + centre] = 0  # the agent itself
            for q in range(area3, per_agent):
                g[base + q] = 0
            for s in range(x):
                box_mask[e, i, s] = s < n_sel
            for s in range(n_sel):
                b = sel_box[s]
                br = box_pos[e, b, 0]
                bc = box_pos[e, b, 1]
                d = best_dir[br, bc]
                for layer in range(2):  # the footprint, then the best next anchor's
                    if layer == 1 and d < 0:
                        break
                    top = br - ar + PAD + (DR[d + 1] if layer == 1 else 0)
                    left = bc - ac + PAD + (DC[d + 1] if layer == 1 else 0)
                    channel = base + uintp(3 + 2 * s + layer) * area
                    for dr in range(2):
                        for dc in range(2):
                            yy = top + dr
                            xc = left + dc
                            if 0 <= yy < WINDOW and 0 <= xc < WINDOW:
                                g[channel + uintp(yy * WINDOW + xc)] = 1
