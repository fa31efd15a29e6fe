"""Local counterfactual of the environment part of the next state (DESIGN.md 3.3).

delta_i(u') = || S_env'(U with u_i := u') - S_env'(U) ||_2 where S_env is the
box anchors (as floats) and the delivered flags, a delivered box keeping its
last anchor. Only boxes enter S_env, and a box's move depends only on

- the push attempts on it (actions of the agents next to it),
- the cells it enters, which must be free at the start of the step (so no
  agent's action this step can change them), and
- box-vs-box conflicts with other able boxes entering a common cell (one pass,
  no cascade: a cancelled box frees nothing, as its target cells were free).

Agent follow chains never change a box's move. So changing a_i changes at
most the two boxes a_i and u' push, plus the able boxes that claim a cell
whose claim count changed. This module re-resolves exactly those boxes
against the baseline resolution of the whole step (``kernels.box_phase``),
O(1) per (agent, alternative); the tests check it against stepping a full
copy of the world for every alternative.
"""

from __future__ import annotations

import numba
import numpy as np

from env_server.kernels import (
    BOX_BASE,
    DC,
    DR,
    PAD,
    able_direction,
    box_phase,
    clear_box_phase,
    clear_claims,
    entering_cells,
    pushed_box,
)

_MAX_TOUCHED = 4  # two changed agents, each with an old and a new pushed box
_MAX_CELLS = 4 * _MAX_TOUCHED  # each touched box: two cells released, two claimed
_MAX_AFFECTED = _MAX_TOUCHED + 4 * _MAX_CELLS  # each changed cell has at most one claimant per side
WORK_SIZE = 2 * _MAX_TOUCHED + 2 * _MAX_CELLS + _MAX_AFFECTED
"""Length of the int64 scratch of ``joint_delta``."""


@numba.njit(cache=True, inline="always")
def _final_anchor(bpos: np.ndarray, b: int, k: int) -> tuple[int, int]:
    if k < 0:
        return bpos[0, b, 0], bpos[0, b, 1]
    return bpos[0, b, 0] + DR[k + 1], bpos[0, b, 1] + DC[k + 1]


@numba.njit(cache=True)
def _add_cells(
    cl_cell: np.ndarray, cl_delta: np.ndarray, ncl: int, wp: int, bpos: np.ndarray, b: int, k: int, delta: int
) -> int:
    r1, c1, r2, c2 = entering_cells(bpos[0, b, 0] + PAD, bpos[0, b, 1] + PAD, k)
    cl_cell[ncl] = r1 * wp + c1
    cl_delta[ncl] = delta
    cl_cell[ncl + 1] = r2 * wp + c2
    cl_delta[ncl + 1] = delta
    return ncl + 2


@numba.njit(cache=True)
def _claims_after(claims: np.ndarray, cl_cell: np.ndarray, cl_delta: np.ndarray, ncl: int, r: int, c: int) -> int:
    count = np.int64(claims[r, c])
    key = r * claims.shape[1] + c
    for s in range(ncl):
        if cl_cell[s] == key:
            count += cl_delta[s]
    return count


@numba.njit(cache=True)
def _add_unique(arr: np.ndarray, n: int, value: int) -> int:
    for s in range(n):
        if arr[s] == value:
            return n
    arr[n] = value
    return n + 1


@numba.njit(cache=True)
def joint_delta(
    occ: np.ndarray,
    apos: np.ndarray,
    bpos: np.ndarray,
    acts: np.ndarray,
    close: bool,
    potential: np.ndarray,
    push_cnt: np.ndarray,
    able_dir: np.ndarray,
    move_dir: np.ndarray,
    claims: np.ndarray,
    agents: np.ndarray,
    new_acts: np.ndarray,
    work: np.ndarray,
    work_cnt: np.ndarray,
) -> float:
    """S_env distance between the next state with ``acts[0, agents[j]] := new_acts[j]`` and the baseline.

    One state: grid occ int32 [1, Hp, Wp], apos int16 [1, N, 2], bpos int16
    [1, M, 2], acts int8 [1, N]. Needs the baseline ``box_phase`` of ``acts`` in push_cnt / able_dir /
    move_dir / claims. ``work`` int64 [WORK_SIZE] and ``work_cnt`` int8
    [_MAX_TOUCHED, 4] are scratch.
    """
    tb = work[:_MAX_TOUCHED]  # boxes whose push attempts change
    tb_dir = work[_MAX_TOUCHED : 2 * _MAX_TOUCHED]  # their able direction after the change
    cl_cell = work[2 * _MAX_TOUCHED : 2 * _MAX_TOUCHED + _MAX_CELLS]  # flat cells whose claim count changes
    cl_delta = work[2 * _MAX_TOUCHED + _MAX_CELLS : 2 * _MAX_TOUCHED + 2 * _MAX_CELLS]
    affected = work[2 * _MAX_TOUCHED + 2 * _MAX_CELLS : WORK_SIZE]  # boxes whose move may change
    wp = occ.shape[2]
    nb = 0
    for j in range(agents.shape[0]):
        i = agents[j]
        if new_acts[j] == acts[0, i]:
            continue
        for step in range(2):
            a = acts[0, i] if step == 0 else new_acts[j]
            b = pushed_box(occ, 0, apos[0, i, 0], apos[0, i, 1], a)
            if b < 0:
                continue
            s = 0
            while s < nb and tb[s] != b:
                s += 1
            if s == nb:
                tb[nb] = b
                for kk in range(4):
                    work_cnt[nb, kk] = push_cnt[b, kk]
                nb += 1
            work_cnt[s, a - 1] += -1 if step == 0 else 1
    ncl = 0
    naf = 0
    for s in range(nb):
        b = tb[s]
        k_new = able_direction(occ, 0, bpos[0, b, 0], bpos[0, b, 1], work_cnt, s, close)
        tb_dir[s] = k_new
        k_old = able_dir[b]
        if k_new != k_old:
            naf = _add_unique(affected, naf, b)
            if k_old >= 0:
                ncl = _add_cells(cl_cell, cl_delta, ncl, wp, bpos, b, k_old, -1)
            if k_new >= 0:
                ncl = _add_cells(cl_cell, cl_delta, ncl, wp, bpos, b, k_new, 1)
    if naf == 0:
        return 0.0
    # The able boxes claiming a changed cell sit right behind it, one per side.
    for s in range(ncl):
        r = cl_cell[s] // wp
        c = cl_cell[s] - r * wp
        for k in range(4):
            v = occ[0, r - DR[k + 1], c - DC[k + 1]]
            if v <= BOX_BASE:
                naf = _add_unique(affected, naf, BOX_BASE - v)
    sq = 0.0
    for s in range(naf):
        b = affected[s]
        k_able = able_dir[b]
        for t in range(nb):
            if tb[t] == b:
                k_able = tb_dir[t]
        k_move = -1
        if k_able >= 0:
            r1, c1, r2, c2 = entering_cells(bpos[0, b, 0] + PAD, bpos[0, b, 1] + PAD, k_able)
            if (
                _claims_after(claims, cl_cell, cl_delta, ncl, r1, c1) == 1
                and _claims_after(claims, cl_cell, cl_delta, ncl, r2, c2) == 1
            ):
                k_move = k_able
        k_base = move_dir[b]
        if k_move == k_base:
            continue
        r_new, c_new = _final_anchor(bpos, b, k_move)
        r_old, c_old = _final_anchor(bpos, b, k_base)
        d_new = 1.0 if k_move >= 0 and potential[r_new, c_new] == 0 else 0.0
        d_old = 1.0 if k_base >= 0 and potential[r_old, c_old] == 0 else 0.0
        sq += (r_new - r_old) ** 2 + (c_new - c_old) ** 2 + (d_new - d_old) ** 2
    return np.sqrt(sq)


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
    claims: np.ndarray,
    pairs: np.ndarray,
    out_single: np.ndarray,
    out_pairs: np.ndarray,
) -> None:
    """Counterfactual sweeps of one state under one joint action.

    The state is written on occ int32 [1, Hp, Wp]; apos int16 [1, N, 2], bpos
    int16 [1, M, 2], acts int8 [1, N]. out_single float32 [N, 5] (pass [0, 5]
    to skip): delta_i(u') for every agent. out_pairs float32 [P, 5, 5] for
    pairs int64 [P, 2]: the distance for the joint change (u_i', u_j').
    """
    nt, _ = box_phase(occ, 0, apos, bpos, acts, 0, close, push_cnt, able_dir, move_dir, touched, claims)
    work = np.empty(WORK_SIZE, dtype=np.int64)
    work_cnt = np.empty((_MAX_TOUCHED, 4), dtype=np.int8)
    one = np.empty(1, dtype=np.int64)
    one_act = np.empty(1, dtype=np.int8)
    for i in range(out_single.shape[0]):
        one[0] = i
        for u in range(5):
            one_act[0] = u
            out_single[i, u] = joint_delta(
                occ, apos, bpos, acts, close, potential, push_cnt, able_dir, move_dir, claims, one, one_act, work, work_cnt
            )
    two = np.empty(2, dtype=np.int64)
    two_act = np.empty(2, dtype=np.int8)
    for p in range(pairs.shape[0]):
        two[0] = pairs[p, 0]
        two[1] = pairs[p, 1]
        for u in range(5):
            two_act[0] = u
            for w in range(5):
                two_act[1] = w
                out_pairs[p, u, w] = joint_delta(
                    occ, apos, bpos, acts, close, potential, push_cnt, able_dir, move_dir, claims, two, two_act, work, work_cnt
                )
    clear_claims(bpos, 0, nt, touched, able_dir, claims)
    clear_box_phase(nt, touched, push_cnt, able_dir, move_dir)
