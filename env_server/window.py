"""Numba kernel writing every agent's 11x11 observation window (docs/INTERFACES.md, "Observation").

Per agent the kernel copies the window rows of the static layers (walls
with padding that reads as wall, goals) and of the agent-cell mirror of the
occupancy grid (see ``env_server.grid``), 11 bytes at a time; in the rows
where the box-cell mirror shows a box it reads the box ids from the grid,
keeping the x nearest by (Chebyshev distance from the agent to the
footprint, box id). The cost is O(1) per agent, whatever the number of
boxes M.
"""

from __future__ import annotations

import numba
import numpy as np
from llvmlite import ir
from numba import types, uintp
from numba.core import cgutils
from numba.extending import intrinsic

from env_server.constants import UNREACHABLE, WINDOW
from env_server.grid import BOX_BASE, DC, DR, PAD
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


@intrinsic
def _copy_row(typingctx, dst, dst_off, src, src_off):  # noqa: ANN001, ANN202 (numba intrinsic signature)
    """dst[dst_off : dst_off + 11] = src[src_off : src_off + 11] for flat uint8 arrays.

    One fixed-size memcpy, which LLVM lowers to two overlapping 8-byte moves;
    a byte loop between two numba arrays (which it cannot prove disjoint)
    stays eleven byte moves.
    """
    sig = types.void(dst, dst_off, src, src_off)

    def codegen(context, builder, signature, args):  # noqa: ANN001, ANN202
        d = context.make_array(signature.args[0])(context, builder, args[0])
        s = context.make_array(signature.args[2])(context, builder, args[2])
        size = context.get_constant(types.intp, WINDOW)
        cgutils.raw_memcpy(builder, builder.gep(d.data, [args[1]]), builder.gep(s.data, [args[3]]), size, 1)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _any_in_row(typingctx, src, off):  # noqa: ANN001, ANN202 (numba intrinsic signature)
    """True when any of the 11 bytes src[off : off + 11] of a flat uint8 array is non-zero (two 8-byte loads)."""
    sig = types.boolean(src, off)

    def codegen(context, builder, signature, args):  # noqa: ANN001, ANN202
        arr = context.make_array(signature.args[0])(context, builder, args[0])
        word = ir.IntType(64)
        first = builder.load(builder.bitcast(builder.gep(arr.data, [args[1]]), word.as_pointer()), align=1)
        last_off = builder.add(args[1], context.get_constant(signature.args[1], WINDOW - 8))
        last = builder.load(builder.bitcast(builder.gep(arr.data, [last_off]), word.as_pointer()), align=1)
        return builder.icmp_unsigned("!=", builder.or_(first, last), ir.Constant(word, 0))

    return sig, codegen


@numba.njit(cache=True, inline="always")
def _box_key(box_pos: np.ndarray, e: int, b: int, ar: int, ac: int) -> np.int64:
    """The rank of box b of copy e for the agent at (ar, ac): (Chebyshev distance to its footprint, box id)."""
    br = box_pos[e, b, 0]
    bc = box_pos[e, b, 1]
    dist = max(max(br - ar, ar - br - 1), max(bc - ac, ac - bc - 1), 0)
    return (np.int64(dist) << 32) | b


@numba.njit(cache=True, inline="always")
def _insert_nearest(sel_box: np.ndarray, sel_key: np.ndarray, n_sel: int, x: int, b: int, key: np.int64) -> int:
    """Box b of rank ``key`` (``_box_key``) into the sorted top-x; returns the new count."""
    if n_sel == x and key >= sel_key[x - 1]:
        return n_sel
    s = n_sel if n_sel < x else x - 1
    while s > 0 and sel_key[s - 1] > key:
        sel_key[s] = sel_key[s - 1]
        sel_box[s] = sel_box[s - 1]
        s -= 1
    sel_key[s] = key
    sel_box[s] = b
    return n_sel + 1 if n_sel < x else n_sel


@numba.njit(cache=True)
def observe_batch(
    occ: np.ndarray,
    agent_cells: np.ndarray,
    box_cells: np.ndarray,
    agent_pos: np.ndarray,
    box_pos: np.ndarray,
    walls_pad: np.ndarray,
    goals_pad: np.ndarray,
    goal_rows: np.ndarray,
    best_dir: np.ndarray,
    grid: np.ndarray,
    box_mask: np.ndarray,
    delivered: np.ndarray,
    far: bool,
) -> None:
    """Write the observation of every agent of every copy.

    occ int32 [E, Hp, Wp] and its mirrors agent_cells, box_cells uint8
    [E, Hp, Wp]; agent_pos int16 [E, N, 2]; box_pos int16 [E, M, 2];
    walls_pad, goals_pad uint8 [Hp, Wp] (1 on walls and padding / on goal
    cells); goal_rows uint8 [Hp] (1 on rows holding a goal); best_dir int8
    [H, W] from ``best_push_directions``; outputs grid uint8 [E, N, 3 + 2x,
    11, 11] (C-contiguous) and box_mask bool [E, N, x]; delivered bool
    [E, M].

    ``far`` (the far-box observation, ``model.far_boxes``): slots the boxes in
    the window leave free go to the nearest live boxes beyond it (O(M) per
    such agent), each drawn as its footprint clamped onto the window's edge
    (the side, or the corner, it lies beyond), with its best next anchor as
    that clamped footprint moved one cell along the push: a direction to walk
    and the way the box must go, not its distance.
    """
    # Flat views and unsigned offsets: numba skips the negative-index check
    # for unsigned indices, which lets LLVM turn the zeroing into a memset.
    # Every offset below is uintp: one signed operand would make numba widen
    # the arithmetic and lose that.
    n_envs, n = agent_pos.shape[0], agent_pos.shape[1]
    x = box_mask.shape[2]
    w = uintp(WINDOW)
    area = uintp(WINDOW * WINDOW)
    area2 = uintp(2 * WINDOW * WINDOW)
    centre = uintp(WINDOW * WINDOW + PAD * WINDOW + PAD)
    per_agent = uintp(grid.shape[2]) * area
    g = grid.reshape(-1)
    occ_flat = occ.reshape(-1)
    agents_flat = agent_cells.reshape(-1)
    boxes_flat = box_cells.reshape(-1)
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
            for q in range(area2, per_agent):
                g[base + q] = 0
            # The window's top-left in padded coordinates is the agent's map cell.
            n_sel = 0
            for y in range(w):
                row = uintp(ar) + y
                src = row * wp + uintp(ac)
                src_e = uintp(e) * plane + src
                dst = base + y * w
                _copy_row(g, dst, walls_flat, src)
                _copy_row(g, dst + area, agents_flat, src_e)
                if goal_rows[row]:
                    _copy_row(g, dst + area2, goals_flat, src)
                if x == 0 or not _any_in_row(boxes_flat, src_e):
                    continue
                for xx in range(w):
                    v = occ_flat[src_e + xx]
                    if v > BOX_BASE:
                        continue
                    b = BOX_BASE - v
                    seen = False
                    for s in range(n_sel):
                        seen = seen or sel_box[s] == b
                    if seen:
                        continue
                    n_sel = _insert_nearest(sel_box, sel_key, n_sel, x, b, _box_key(box_pos, e, b, ar, ac))
            if far and n_sel < x:
                # Every box meeting the window is selected by now, and every box beyond it is farther away.
                for b in range(box_pos.shape[1]):
                    seen = delivered[e, b]
                    for s in range(n_sel):
                        seen = seen or sel_box[s] == b
                    if not seen:
                        n_sel = _insert_nearest(sel_box, sel_key, n_sel, x, b, _box_key(box_pos, e, b, ar, ac))
            g[base + centre] = 0  # the agent itself
            for s in range(x):
                box_mask[e, i, s] = s < n_sel
            for s in range(n_sel):
                b = sel_box[s]
                br = box_pos[e, b, 0]
                bc = box_pos[e, b, 1]
                d = best_dir[br, bc]
                top0 = br - ar + PAD
                left0 = bc - ac + PAD
                if top0 < -1 or top0 >= WINDOW or left0 < -1 or left0 >= WINDOW:  # beyond the window (far only)
                    top0 = min(max(top0, 0), WINDOW - 2)
                    left0 = min(max(left0, 0), WINDOW - 2)
                for layer in range(2):  # the footprint, then the best next anchor's
                    if layer == 1 and d < 0:
                        break
                    top = top0 + (DR[d + 1] if layer == 1 else 0)
                    left = left0 + (DC[d + 1] if layer == 1 else 0)
                    channel = base + uintp(3 + 2 * s + layer) * area
                    for dr in range(2):
                        for dc in range(2):
                            yy = top + dr
                            xc = left + dc
                            if 0 <= yy < WINDOW and 0 <= xc < WINDOW:
                                g[channel + uintp(yy * WINDOW + xc)] = 1
