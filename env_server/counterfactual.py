"""Local counterfactuals of the environment part of the next state (DESIGN.md 3.3, docs/PROBE.md).

S_env is the box anchors (as floats) and the delivered flags, a delivered box
keeping its last anchor. For a deviation (u_i := u', or u_i, u_j := u', w'
together) one kernel gives both things the labels need:

- the distance delta = || S_env'(deviated U) - S_env'(U) ||_2, and
- the effect set E = { b : box b's next state differs }, ids ascending.

Why it is local: a box's move depends only on

- the push attempts on it (actions of the agents next to it),
- the cells it enters, which must be free at the start of the step (so no
  agent's action this step can change them), and
- box-vs-box conflicts with other able boxes entering a common cell (one pass,
  no cascade: a cancelled box frees nothing, as its target cells were free).

Agent follow chains never change a box's move, and a box's next state differs
exactly when its move direction does (different directions give different
anchors; the delivered flag only changes with the anchor). So changing a_i
(or a_i and a_j together) changes the push attempts of at most two (four)
boxes; only those whose able direction changes alter any claim count, and only
the able boxes claiming one of those cells can change their move. The caller
runs the box rules of the whole step once (``kernels.box_phase``, on the
world's own grid), then ``sweep_kernel`` re-resolves exactly those few boxes
for every query: O(1) per (agent, alternative) whatever the
size of the world. The tests check both outputs against stepping a full copy
of the world for every query (``BoxPushCore.branch``).
"""

from __future__ import annotations

import numba
import numpy as np

from env_server.grid import BOX_BASE, DC, DR, PAD
from env_server.kernels import able_direction, entering_cells, pushed_box

__all__ = ["MAX_EFFECT_BOXES", "sweep_kernel"]

_MAX_TOUCHED = 4
"""Boxes whose push attempts a query changes: two agents, each with an old and a new pushed box."""
_MAX_CELLS = 4 * _MAX_TOUCHED
"""Cells whose claim count a query changes: each touched box releases two and claims two."""
MAX_EFFECT_BOXES = _MAX_TOUCHED + 4 * _MAX_CELLS
"""Boxes whose move a query may change: the touched ones and one claimant per side of each changed cell."""


@numba.njit(cache=True)
def sweep_kernel(
    occ: np.ndarray, apos: np.ndarray, bpos: np.ndarray, acts: np.ndarray, close: bool, potential: np.ndarray,
    push_cnt: np.ndarray, able_dir: np.ndarray, move_dir: np.ndarray, touched: np.ndarray, n_touched: np.ndarray,
    claims: np.ndarray, n_agents_swept: int, pairs: np.ndarray, out_dist: np.ndarray, out_sets: np.ndarray,
) -> int:
    """S_env distances and effect sets of one state under one joint action, for many deviations.

    The state is written on grid occ[0] (occ int32 [K, Hp, Wp]); apos int16
    [1, N, 2], bpos int16 [1, M, 2], acts int8 [1, N]; the box scratch at
    index 0 holds ``kernels.box_phase`` of this state and is cleared here.
    Q = 5 * n_agents_swept + 25 * P queries: query 5 i + u is the single
    deviation u_i := u of agent i < n_agents_swept, then query
    5 n_agents_swept + 25 p + 5 u + w is the joint deviation (u_i, u_j) := (u, w)
    of pair p = (i, j) in pairs int64 [P, 2].
    Outputs, each skipped when its first axis is 0: out_dist float32 [Q], the
    distances; out_sets int32 [Q, MAX_EFFECT_BOXES], filled with -1 by the
    caller, the effect sets ascending. Returns the largest set size.
    """
    nt = n_touched[0]
    wp = occ.shape[2]
    for t in range(nt):  # box_phase leaves claims clean: rebuild the baseline counts
        b = touched[0, t]
        k = able_dir[0, b]
        if k >= 0:
            r1, c1, r2, c2 = entering_cells(bpos[0, b, 0] + PAD, bpos[0, b, 1] + PAD, k)
            claims[r1, c1] += 1
            claims[r2, c2] += 1
    tb = np.empty(_MAX_TOUCHED, dtype=np.int64)  # boxes whose push attempts change
    tb_dir = np.empty(_MAX_TOUCHED, dtype=np.int64)  # their able direction after the change
    tcnt = np.zeros((1, _MAX_TOUCHED, 4), dtype=np.int8)  # their push attempts after the change
    cl_cell = np.empty(_MAX_CELLS, dtype=np.int64)  # flat cells whose claim count changes, and by how much
    cl_delta = np.empty(_MAX_CELLS, dtype=np.int64)
    affected = np.empty(MAX_EFFECT_BOXES, dtype=np.int64)  # boxes whose move may change
    changed = np.empty(MAX_EFFECT_BOXES, dtype=np.int64)  # boxes whose move does change
    new_dir = np.empty(MAX_EFFECT_BOXES, dtype=np.int64)  # and their direction after it
    ch_agent = np.empty(2, dtype=np.int64)
    ch_act = np.empty(2, dtype=np.int64)
    pushes_now = np.empty(apos.shape[1], dtype=np.bool_)  # [N] whether the agent pushes a box under U
    for i in range(apos.shape[1]):
        pushes_now[i] = pushed_box(occ, 0, apos[0, i, 0], apos[0, i, 1], acts[0, i]) >= 0
    n_single_q = 5 * n_agents_swept
    want_dist = out_dist.shape[0] > 0
    want_sets = out_sets.shape[0] > 0
    largest = 0
    for q in range(n_single_q + 25 * pairs.shape[0]):
        if q < n_single_q:
            n_ch = 1
            ch_agent[0] = q // 5
            ch_act[0] = q % 5
        else:
            n_ch = 2
            p = (q - n_single_q) // 25
            uw = (q - n_single_q) % 25
            ch_agent[0] = pairs[p, 0]
            ch_act[0] = uw // 5
            ch_agent[1] = pairs[p, 1]
            ch_act[1] = uw % 5
        # Most deviations touch no box (no changed agent pushes one under its old or its new action) and
        # change nothing: settling them with a look-up or two keeps the sweep at a few compares per agent.
        touches = False
        for j in range(n_ch):
            i = ch_agent[j]
            if ch_act[j] != acts[0, i] and (
                pushes_now[i] or pushed_box(occ, 0, apos[0, i, 0], apos[0, i, 1], ch_act[j]) >= 0
            ):
                touches = True
        if not touches:
            if want_dist:
                out_dist[q] = 0.0
            continue
        # Re-resolve: the boxes whose move this deviation changes go to changed[:n_changed], their move
        # direction after it to new_dir (-1 stays). Written out here rather than in a helper: an
        # inline="always" helper of 20 array arguments measured 5-10x slower (numba keeps the reference
        # counting of every array argument per call), more than the rules themselves cost.
        # push attempts after the change
        nb = 0
        for j in range(n_ch):
            i = ch_agent[j]
            if ch_act[j] == acts[0, i]:
                continue
            for side in range(2):
                a = acts[0, i] if side == 0 else ch_act[j]
                b = pushed_box(occ, 0, apos[0, i, 0], apos[0, i, 1], a)
                if b < 0:
                    continue
                slot = 0
                while slot < nb and tb[slot] != b:
                    slot += 1
                if slot == nb:
                    tb[nb] = b
                    for kk in range(4):
                        tcnt[0, nb, kk] = push_cnt[0, b, kk]
                    nb += 1
                tcnt[0, slot, a - 1] += -1 if side == 0 else 1
        # touched boxes whose able direction changes release and claim cells
        ncl = 0
        naf = 0
        for slot in range(nb):
            b = tb[slot]
            k_new = able_direction(occ, 0, bpos[0, b, 0], bpos[0, b, 1], tcnt, 0, slot, close)
            tb_dir[slot] = k_new
            k_old = able_dir[0, b]
            if k_new == k_old:
                continue
            affected[naf] = b
            naf += 1
            for side in range(2):
                k = k_old if side == 0 else k_new
                if k < 0:
                    continue
                r1, c1, r2, c2 = entering_cells(bpos[0, b, 0] + PAD, bpos[0, b, 1] + PAD, k)
                cl_cell[ncl] = r1 * wp + c1
                cl_cell[ncl + 1] = r2 * wp + c2
                cl_delta[ncl] = cl_delta[ncl + 1] = -1 if side == 0 else 1
                ncl += 2
        if naf == 0:
            n_changed = 0
        else:
            # an able box claiming a changed (free) cell has a footprint cell right behind it
            for m in range(ncl):
                r = cl_cell[m] // wp
                c = cl_cell[m] - r * wp
                for k in range(4):
                    v = occ[0, r - DR[k + 1], c - DC[k + 1]]
                    if v <= BOX_BASE:
                        b = BOX_BASE - v
                        known = False
                        for f in range(naf):
                            known = known or affected[f] == b
                        if not known:
                            affected[naf] = b
                            naf += 1
            n_changed = 0
            for f in range(naf):
                b = affected[f]
                k_able = able_dir[0, b]
                for slot in range(nb):
                    if tb[slot] == b:
                        k_able = tb_dir[slot]
                k_move = -1
                if k_able >= 0:
                    r1, c1, r2, c2 = entering_cells(bpos[0, b, 0] + PAD, bpos[0, b, 1] + PAD, k_able)
                    n1 = np.int64(claims[r1, c1])
                    n2 = np.int64(claims[r2, c2])
                    for m in range(ncl):
                        if cl_cell[m] == r1 * wp + c1:
                            n1 += cl_delta[m]
                        if cl_cell[m] == r2 * wp + c2:
                            n2 += cl_delta[m]
                    if n1 == 1 and n2 == 1:
                        k_move = k_able
                if k_move != move_dir[0, b]:
                    changed[n_changed] = b
                    new_dir[n_changed] = k_move
                    n_changed += 1
        if want_dist:
            sq = 0.0
            for f in range(n_changed):
                b = changed[f]
                k_move = new_dir[f]
                k_base = move_dir[0, b]
                # DR[0] = DC[0] = 0, so direction -1 (stays) gives the anchor itself
                r_new = bpos[0, b, 0] + DR[k_move + 1]
                c_new = bpos[0, b, 1] + DC[k_move + 1]
                r_old = bpos[0, b, 0] + DR[k_base + 1]
                c_old = bpos[0, b, 1] + DC[k_base + 1]
                d_new = 1.0 if k_move >= 0 and potential[r_new, c_new] == 0 else 0.0
                d_old = 1.0 if k_base >= 0 and potential[r_old, c_old] == 0 else 0.0
                sq += (r_new - r_old) ** 2 + (c_new - c_old) ** 2 + (d_new - d_old) ** 2
            out_dist[q] = np.sqrt(sq)
        if want_sets:
            for f in range(n_changed):  # insertion keeps the set ascending (a handful of boxes)
                b = changed[f]
                pos = f
                while pos > 0 and out_sets[q, pos - 1] > b:
                    out_sets[q, pos] = out_sets[q, pos - 1]
                    pos -= 1
                out_sets[q, pos] = b
            largest = max(largest, n_changed)
    for t in range(nt):
        b = touched[0, t]
        k = able_dir[0, b]
        if k >= 0:
            r1, c1, r2, c2 = entering_cells(bpos[0, b, 0] + PAD, bpos[0, b, 1] + PAD, k)
            claims[r1, c1] = 0
            claims[r2, c2] = 0
        for kk in range(4):
            push_cnt[0, b, kk] = 0
        able_dir[0, b] = -1
        move_dir[0, b] = -1
    return largest
