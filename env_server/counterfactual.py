"""Local counterfactual of the environment part of the next state (DESIGN.md 3.3).

delta_i(u') = || S_env'(U with u_i := u') - S_env'(U) ||_2 where S_env is the
box anchors (as floats) and the delivered flags, a delivered box keeping its
last anchor. Only boxes enter S_env, and a box's move depends only on

- the push attempts on it (actions of the agents next to it),
- the cells it enters, which must be free at the start of the step (so no
  agent's action this step can change them), and
- box-vs-box conflicts with other able boxes entering a common cell (one pass,
  no cascade: a cancelled box frees nothing, as its target cells were free).

Agent follow chains never change a box's move. So changing a_i (or a_i and
a_j together) changes the push attempts of at most two (four) boxes; only
those whose able direction changes alter any claim count, and only the able
boxes claiming one of those cells can change their move. The kernel runs the
box rules of the whole step once (``kernels.box_phase``), then re-resolves
exactly those few boxes for every query: O(1) per (agent, alternative). The
tests check it against stepping a full copy of the world for every query.
"""

from __future__ import annotations

import numba
import numpy as np

from env_server.grid import BOX_BASE, DC, DR, PAD
from env_server.kernels import able_direction, entering_cells, pushed_box

_MAX_TOUCHED = 4
"""Boxes whose push attempts a query changes: two agents, each with an old and a new pushed box."""
_MAX_CELLS = 4 * _MAX_TOUCHED
"""Cells whose claim count a query changes: each touched box releases two and claims two."""
_MAX_AFFECTED = _MAX_TOUCHED + 4 * _MAX_CELLS
"""Boxes whose move a query may change: the touched ones and one claimant per side of each changed cell."""


@numba.njit(cache=True)
def counterfactual_kernel(
    occ: np.ndarray,
    apos: np.ndarray,
    bpos: np.ndarray,
    acts: np.ndarray,
    close: bool,
    potential: np.ndarray,
    push_cnt: np.ndarray,
    able_dir: np.ndarray,
    move_dir: np.ndarray,
    touched: np.ndarray,
    n_touched: np.ndarray,
    claims: np.ndarray,
    n_agents_swept: int,
    pairs: np.ndarray,
    out: np.ndarray,
) -> None:
    """S_env distances of one state under one joint action, for many deviations.

    The state is written on grid occ[0] (occ int32 [K, Hp, Wp]); apos int16
    [1, N, 2], bpos int16 [1, M, 2], acts int8 [1, N]; the box scratch at
    index 0 holds ``kernels.box_phase`` of this state and is cleared here.
    out float32 [Q],
    Q = 5 * n_agents_swept + 25 * P: first query 5 i + u is the single
    deviation u_i := u of agent i < n_agents_swept, then query
    5 n_agents_swept + 25 p + 5 u + w is the joint deviation (u_i, u_j) := (u, w)
    of pair p = (i, j) in pairs int64 [P, 2].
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
    affected = np.empty(_MAX_AFFECTED, dtype=np.int64)  # boxes whose move may change
    ch_agent = np.empty(2, dtype=np.int64)
    ch_act = np.empty(2, dtype=np.int64)
    n_single_q = 5 * n_agents_swept
    for q in range(out.shape[0]):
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
            out[q] = 0.0
            continue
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
        sq = 0.0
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
            k_base = move_dir[0, b]
            if k_move == k_base:
                continue
            # DR[0] = DC[0] = 0, so direction -1 (stays) gives the anchor itself
            r_new = bpos[0, b, 0] + DR[k_move + 1]
            c_new = bpos[0, b, 1] + DC[k_move + 1]
            r_old = bpos[0, b, 0] + DR[k_base + 1]
            c_old = bpos[0, b, 1] + DC[k_base + 1]
            d_new = 1.0 if k_move >= 0 and potential[r_new, c_new] == 0 else 0.0
            d_old = 1.0 if k_base >= 0 and potential[r_old, c_old] == 0 else 0.0
            sq += (r_new - r_old) ** 2 + (c_new - c_old) ** 2 + (d_new - d_old) ** 2
        out[q] = np.sqrt(sq)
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
