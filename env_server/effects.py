"""Per-box local counterfactual effects: which boxes a deviation changes (DESIGN.md 3.3, docs/PROBE.md).

``core.counterfactual`` gives the size of the change of S_env under each single
deviation; the related labels also need *which* boxes change. For agent i and
alternative action u', the effect set is

    E_i(u') = { b : box b's next state (anchor, delivered flag) under U with u_i := u'
                    differs from its next state under U }

and for a pair (i, j) and a joint deviation (u_i', u_j') likewise with both
actions replaced.

Why it is local (docs/ENVIRONMENT.md, rules 1-2): a box's move depends only on
the push attempts on it, on the two cells it enters (which must be free at the
start of the step, so no action can change them) and on other able boxes
claiming one of those cells (one pass, no cascade). Agent moves never change a
box's move, and a box's next state differs exactly when its move direction
differs (different directions give different anchors; the delivered flag only
changes with the anchor). So against the baseline box phase of the whole step,
a deviation can only change the boxes the changed agents push (before and
after the change) and the able boxes contesting a cell whose claim count
changed; those are re-resolved, O(1) per (agent, alternative) whatever the
size of the world.

The kernels here are self-contained (their own occupancy grid, no wall
padding: the border is wall, so every cell an agent or a box can reach lies in
the map) and depend on the world only through its public types; the tests
(``tests/env_server/test_effects.py``) check every set against stepping a full
branch per deviation with ``BoxPushCore.branch``.

Results are padded int32 arrays, ids ascending, -1 padding; the last axis K is
the largest set found in the call (at least 1).
"""

from __future__ import annotations

import numba
import numpy as np

from env_server.constants import ACTION_DELTAS, NUM_ACTIONS, Mode, parse_mode
from env_server.errors import BoxPushError
from env_server.kernels import entering_cells
from env_server.layout import Layout
from env_server.state import EnvState

__all__ = ["MAX_EFFECT_BOXES", "EffectSweep"]

_EMPTY = -1
"""Grid code of free floor."""
_WALL = -2
"""Grid code of walls."""
_BOX_BASE = -3
"""Box b is stored as _BOX_BASE - b; agent i as i."""
_DR = tuple(d[0] for d in ACTION_DELTAS)
_DC = tuple(d[1] for d in ACTION_DELTAS)

_MAX_TOUCHED = 4
"""Boxes whose push attempts a joint deviation changes: two agents, each an old and a new pushed box."""
_MAX_CELLS = 4 * _MAX_TOUCHED
"""Cells whose claim count changes: per touched box two cells released and two claimed."""
MAX_EFFECT_BOXES = _MAX_TOUCHED + 4 * _MAX_CELLS
"""Upper bound on the boxes one (joint) deviation can change (each changed cell has one claimant per side)."""


@numba.njit(cache=True)
def _pushed_box(occ: np.ndarray, apos: np.ndarray, i: int, a: int) -> int:
    """Box that agent i pushes with action a, or -1: moving into a box cell is only possible from a pusher cell."""
    if a == 0:
        return -1
    v = occ[apos[i, 0] + _DR[a], apos[i, 1] + _DC[a]]
    return _BOX_BASE - v if v <= _BOX_BASE else -1


@numba.njit(cache=True)
def _able_direction(occ: np.ndarray, bpos: np.ndarray, b: int, counts: np.ndarray, close: bool) -> int:
    """Direction k box b moves in before box-vs-box conflicts, or -1 (counts int [4]: attempts per direction)."""
    k = -1
    for kk in range(4):
        if counts[kk] > 0:
            if k >= 0:
                return -1
            k = kk
    if k < 0 or (close and counts[k] < 2):
        return -1
    r1, c1, r2, c2 = entering_cells(bpos[b, 0], bpos[b, 1], k)
    if occ[r1, c1] != _EMPTY or occ[r2, c2] != _EMPTY:
        return -1
    return k


@numba.njit(cache=True)
def write_entities(occ: np.ndarray, apos: np.ndarray, bpos: np.ndarray, delivered: np.ndarray) -> int:
    """Write agents and undelivered boxes on an entity-free grid; -1, or the first bad entity (agent i, box N + b).

    A bad entity (off the floor, overlapping) leaves the grid as it was.
    """
    h, w = occ.shape
    n = apos.shape[0]
    bad = -1
    for b in range(bpos.shape[0]):
        if delivered[b]:
            continue
        r, c = bpos[b, 0], bpos[b, 1]
        if r < 0 or c < 0 or r + 2 > h or c + 2 > w or (
            occ[r, c] != _EMPTY or occ[r, c + 1] != _EMPTY or occ[r + 1, c] != _EMPTY or occ[r + 1, c + 1] != _EMPTY
        ):
            bad = n + b
            break
        occ[r : r + 2, c : c + 2] = _BOX_BASE - b
    if bad < 0:
        for i in range(n):
            r, c = apos[i, 0], apos[i, 1]
            if r < 0 or c < 0 or r >= h or c >= w or occ[r, c] != _EMPTY:
                bad = i
                break
            occ[r, c] = i
    if bad >= n:  # box bad - n failed: the boxes before it are on the grid, no agent yet
        erase_entities(occ, apos[:0], bpos[: bad - n], delivered)
    elif bad >= 0:  # agent bad failed: every box and the agents before it are on the grid
        erase_entities(occ, apos[:bad], bpos, delivered)
    return bad


@numba.njit(cache=True)
def erase_entities(occ: np.ndarray, apos: np.ndarray, bpos: np.ndarray, delivered: np.ndarray) -> None:
    """Turn the cells of the given agents and undelivered boxes back into floor (bpos may be a prefix)."""
    for i in range(apos.shape[0]):
        occ[apos[i, 0], apos[i, 1]] = _EMPTY
    for b in range(bpos.shape[0]):
        if not delivered[b]:
            r, c = bpos[b, 0], bpos[b, 1]
            occ[r : r + 2, c : c + 2] = _EMPTY


@numba.njit(cache=True)
def _box_phase(
    occ: np.ndarray, apos: np.ndarray, bpos: np.ndarray, acts: np.ndarray, close: bool,
    push_cnt: np.ndarray, able_dir: np.ndarray, move_dir: np.ndarray, touched: np.ndarray, claims: np.ndarray,
) -> int:
    """Rules 1-2 of the baseline: push_cnt [M, 4], able_dir [M], move_dir [M], claims [H, W] of the
    ``n_touched`` boxes listed in ``touched`` (returned); ``_clear_box_phase`` returns them to rest."""
    nt = 0
    for i in range(apos.shape[0]):
        b = _pushed_box(occ, apos, i, acts[i])
        if b < 0:
            continue
        if push_cnt[b, 0] == 0 and push_cnt[b, 1] == 0 and push_cnt[b, 2] == 0 and push_cnt[b, 3] == 0:
            touched[nt] = b
            nt += 1
        push_cnt[b, acts[i] - 1] += 1
    for t in range(nt):
        b = touched[t]
        k = _able_direction(occ, bpos, b, push_cnt[b], close)
        able_dir[b] = k
        if k >= 0:
            r1, c1, r2, c2 = entering_cells(bpos[b, 0], bpos[b, 1], k)
            claims[r1, c1] += 1
            claims[r2, c2] += 1
    for t in range(nt):
        b = touched[t]
        k = able_dir[b]
        if k >= 0:
            r1, c1, r2, c2 = entering_cells(bpos[b, 0], bpos[b, 1], k)
            if claims[r1, c1] == 1 and claims[r2, c2] == 1:
                move_dir[b] = k
    return nt


@numba.njit(cache=True)
def _clear_box_phase(
    bpos: np.ndarray, nt: int, touched: np.ndarray, push_cnt: np.ndarray, able_dir: np.ndarray,
    move_dir: np.ndarray, claims: np.ndarray,
) -> None:
    for t in range(nt):
        b = touched[t]
        k = able_dir[b]
        if k >= 0:
            r1, c1, r2, c2 = entering_cells(bpos[b, 0], bpos[b, 1], k)
            claims[r1, c1] = 0
            claims[r2, c2] = 0
        push_cnt[b, :] = 0
        able_dir[b] = -1
        move_dir[b] = -1


@numba.njit(cache=True)
def _add_unique(arr: np.ndarray, n: int, value: int) -> int:
    for s in range(n):
        if arr[s] == value:
            return n
    arr[n] = value
    return n + 1


@numba.njit(cache=True)
def _claims_after(claims: np.ndarray, cl_cell: np.ndarray, cl_delta: np.ndarray, ncl: int, r: int, c: int) -> int:
    """Claim count of cell (r, c) after the deviation: the baseline plus the changes listed so far."""
    count = np.int64(claims[r, c])
    key = r * claims.shape[1] + c
    for s in range(ncl):
        if cl_cell[s] == key:
            count += cl_delta[s]
    return count


@numba.njit(cache=True)
def changed_boxes(
    occ: np.ndarray, apos: np.ndarray, bpos: np.ndarray, acts: np.ndarray, close: bool,
    push_cnt: np.ndarray, able_dir: np.ndarray, move_dir: np.ndarray, claims: np.ndarray,
    agents: np.ndarray, new_acts: np.ndarray, tb: np.ndarray, tb_cnt: np.ndarray, tb_dir: np.ndarray,
    cl_cell: np.ndarray, cl_delta: np.ndarray, affected: np.ndarray, out: np.ndarray,
) -> int:
    """Boxes whose move changes when ``acts[agents[j]] := new_acts[j]``, written ascending to ``out``.

    Needs the baseline ``_box_phase`` of ``acts``. Scratch: tb int64 [_MAX_TOUCHED]
    (boxes whose push attempts change), tb_cnt int8 [_MAX_TOUCHED, 4] (their
    attempts after the change), tb_dir int64 [_MAX_TOUCHED] (their able direction
    after it), cl_cell / cl_delta int64 [_MAX_CELLS] (flat cells whose claim count
    changes, and by how much), affected int64 [MAX_EFFECT_BOXES]; out int32
    [MAX_EFFECT_BOXES]. Returns how many boxes were written.
    """
    wp = occ.shape[1]
    nb = 0
    for j in range(agents.shape[0]):
        i = agents[j]
        if new_acts[j] == acts[i]:
            continue
        for step in range(2):
            a = acts[i] if step == 0 else new_acts[j]
            b = _pushed_box(occ, apos, i, a)
            if b < 0:
                continue
            s = 0
            while s < nb and tb[s] != b:
                s += 1
            if s == nb:
                tb[nb] = b
                tb_cnt[nb, :] = push_cnt[b, :]
                nb += 1
            tb_cnt[s, a - 1] += -1 if step == 0 else 1
    ncl = 0
    naf = 0
    for s in range(nb):
        b = tb[s]
        k_new = _able_direction(occ, bpos, b, tb_cnt[s], close)
        tb_dir[s] = k_new
        k_old = able_dir[b]
        if k_new == k_old:
            continue
        naf = _add_unique(affected, naf, b)
        for change in range(2):  # release the old claim, make the new one
            k = k_old if change == 0 else k_new
            delta = -1 if change == 0 else 1
            if k >= 0:
                r1, c1, r2, c2 = entering_cells(bpos[b, 0], bpos[b, 1], k)
                cl_cell[ncl] = r1 * wp + c1
                cl_cell[ncl + 1] = r2 * wp + c2
                cl_delta[ncl] = delta
                cl_delta[ncl + 1] = delta
                ncl += 2
    if naf == 0:
        return 0
    # A box claiming a changed cell X in direction k has a footprint cell at X - delta_k: one per side.
    for s in range(ncl):
        r = cl_cell[s] // wp
        c = cl_cell[s] - r * wp
        for k in range(4):
            v = occ[r - _DR[k + 1], c - _DC[k + 1]]
            if v <= _BOX_BASE:
                naf = _add_unique(affected, naf, _BOX_BASE - v)
    n_out = 0
    for s in range(naf):
        b = affected[s]
        k_able = able_dir[b]
        for t in range(nb):
            if tb[t] == b:
                k_able = tb_dir[t]
        k_move = -1
        if k_able >= 0:
            r1, c1, r2, c2 = entering_cells(bpos[b, 0], bpos[b, 1], k_able)
            if (
                _claims_after(claims, cl_cell, cl_delta, ncl, r1, c1) == 1
                and _claims_after(claims, cl_cell, cl_delta, ncl, r2, c2) == 1
            ):
                k_move = k_able
        if k_move != move_dir[b]:
            pos = n_out  # insertion keeps out ascending (a handful of boxes)
            while pos > 0 and out[pos - 1] > b:
                out[pos] = out[pos - 1]
                pos -= 1
            out[pos] = b
            n_out += 1
    return n_out


@numba.njit(cache=True)
def effects_kernel(
    occ: np.ndarray, apos: np.ndarray, bpos: np.ndarray, acts: np.ndarray, close: bool,
    push_cnt: np.ndarray, able_dir: np.ndarray, move_dir: np.ndarray, touched: np.ndarray, claims: np.ndarray,
    pairs: np.ndarray, out_single: np.ndarray, out_pairs: np.ndarray,
) -> int:
    """Effect sets of one state written on ``occ`` under joint action acts int8 [N].

    out_single int32 [N, 5, MAX_EFFECT_BOXES] (pass [0, 5, MAX_EFFECT_BOXES] to
    skip) and out_pairs int32 [P, 5, 5, MAX_EFFECT_BOXES] for pairs int64 [P, 2],
    both filled with -1 by the caller. Returns the largest set size written.
    """
    nt = _box_phase(occ, apos, bpos, acts, close, push_cnt, able_dir, move_dir, touched, claims)
    tb = np.empty(_MAX_TOUCHED, dtype=np.int64)
    tb_cnt = np.empty((_MAX_TOUCHED, 4), dtype=np.int8)
    tb_dir = np.empty(_MAX_TOUCHED, dtype=np.int64)
    cl_cell = np.empty(_MAX_CELLS, dtype=np.int64)
    cl_delta = np.empty(_MAX_CELLS, dtype=np.int64)
    affected = np.empty(MAX_EFFECT_BOXES, dtype=np.int64)
    largest = 0
    one = np.empty(1, dtype=np.int64)
    one_act = np.empty(1, dtype=np.int8)
    # Most agents push no box under either action: their sets are empty, and skipping the call
    # (18 array arguments) is what keeps the sweep at the cost of the plain counterfactual.
    for i in range(out_single.shape[0]):
        one[0] = i
        pushes_now = _pushed_box(occ, apos, i, acts[i]) >= 0
        for u in range(NUM_ACTIONS):
            if not pushes_now and _pushed_box(occ, apos, i, u) < 0:
                continue
            one_act[0] = u
            count = changed_boxes(occ, apos, bpos, acts, close, push_cnt, able_dir, move_dir, claims, one, one_act,
                                  tb, tb_cnt, tb_dir, cl_cell, cl_delta, affected, out_single[i, u])
            largest = max(largest, count)
    two = np.empty(2, dtype=np.int64)
    two_act = np.empty(2, dtype=np.int8)
    for p in range(pairs.shape[0]):
        i, j = pairs[p, 0], pairs[p, 1]
        two[0] = i
        two[1] = j
        pushes_now = _pushed_box(occ, apos, i, acts[i]) >= 0 or _pushed_box(occ, apos, j, acts[j]) >= 0
        for u in range(NUM_ACTIONS):
            two_act[0] = u
            i_pushes = pushes_now or _pushed_box(occ, apos, i, u) >= 0
            for w in range(NUM_ACTIONS):
                if not i_pushes and _pushed_box(occ, apos, j, w) < 0:
                    continue
                two_act[1] = w
                count = changed_boxes(occ, apos, bpos, acts, close, push_cnt, able_dir, move_dir, claims, two, two_act,
                                      tb, tb_cnt, tb_dir, cl_cell, cl_delta, affected, out_pairs[p, u, w])
                largest = max(largest, count)
    _clear_box_phase(bpos, nt, touched, push_cnt, able_dir, move_dir, claims)
    return largest


class EffectSweep:
    """Per-box counterfactual effects of single and joint deviations on one layout (module docstring).

    Holds its own entity-free occupancy grid and scratch, so it is independent
    of any core (and, like a core, not thread-safe).
    """

    def __init__(self, layout: Layout, mode: Mode | str = Mode.CLOSE) -> None:
        if not isinstance(layout, Layout):
            raise BoxPushError(f"layout must be an env_server.layout.Layout, got {type(layout).__name__}")
        self.mode = parse_mode(mode)
        self.layout = layout
        self._grid = np.where(layout.walls, _WALL, _EMPTY).astype(np.int32)  # int32 [H, W], entity-free at rest
        m, n = layout.n_boxes, layout.n_agents
        self._push_cnt = np.zeros((m, 4), dtype=np.int8)  # [M, 4]
        self._able_dir = np.full(m, -1, dtype=np.int8)  # [M]
        self._move_dir = np.full(m, -1, dtype=np.int8)  # [M]
        self._touched = np.zeros(n, dtype=np.int32)  # [N]
        self._claims = np.zeros(self._grid.shape, dtype=np.uint8)  # [H, W]

    @property
    def n_agents(self) -> int:
        return self.layout.n_agents

    def single(self, state: EnvState, joint_action: np.ndarray) -> np.ndarray:
        """int32 [N, 5, K]: E_i(u') for every agent i and action u' (empty at u' = u_i)."""
        out, _ = self._run(state, joint_action, np.zeros((0, 2), dtype=np.int64), True)
        return out

    def pairs(self, state: EnvState, joint_action: np.ndarray, pairs: np.ndarray) -> np.ndarray:
        """int32 [P, 5, 5, K]: the effect set of each joint deviation (u_i', u_j') of each pair in pairs int [P, 2]."""
        _, out = self._run(state, joint_action, self._check_pairs(pairs), False)
        return out

    def sweep(self, state: EnvState, joint_action: np.ndarray, pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Both at once, sharing one baseline: (int32 [N, 5, K], int32 [P, 5, 5, K]) with one K."""
        return self._run(state, joint_action, self._check_pairs(pairs), True)

    # ------------------------------------------------------------------ internals

    def _check_pairs(self, pairs: np.ndarray) -> np.ndarray:
        p = np.asarray(pairs)
        integer = p.dtype != np.bool_ and np.issubdtype(p.dtype, np.integer)
        if p.ndim != 2 or p.shape[1] != 2 or (p.size and not integer):
            raise BoxPushError(f"pairs must be integers of shape (P, 2), got {p.dtype} {p.shape}")
        p = np.ascontiguousarray(p, dtype=np.int64)
        if p.size and (p.min() < 0 or p.max() >= self.n_agents):
            raise BoxPushError(f"pairs hold agent indices outside 0..{self.n_agents - 1}")
        if np.any(p[:, 0] == p[:, 1]):
            raise BoxPushError("pairs must join two different agents")
        return p

    def _check_action(self, joint_action: np.ndarray) -> np.ndarray:
        acts = np.asarray(joint_action)
        if acts.shape != (self.n_agents,):
            raise BoxPushError(f"joint_action must have shape ({self.n_agents},), got {acts.shape}")
        if acts.dtype == np.bool_ or not np.issubdtype(acts.dtype, np.integer):
            raise BoxPushError(f"joint_action must be integers in 0..{NUM_ACTIONS - 1}, got dtype {acts.dtype}")
        if acts.size and (acts.min() < 0 or acts.max() >= NUM_ACTIONS):
            bad = int(np.flatnonzero((acts < 0) | (acts >= NUM_ACTIONS))[0])
            raise BoxPushError(f"action {acts[bad]} of agent {bad} is out of range 0..{NUM_ACTIONS - 1}")
        return np.ascontiguousarray(acts, dtype=np.int8)

    def _check_state(self, state: EnvState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if not isinstance(state, EnvState):
            raise BoxPushError(f"state must be an EnvState (from snapshot), got {type(state).__name__}")
        n, m = self.layout.n_agents, self.layout.n_boxes
        arrays = []
        for name, shape, dtype in (("agent_pos", (n, 2), np.int16), ("box_pos", (m, 2), np.int16),
                                   ("delivered", (m,), np.bool_)):
            arr = np.asarray(getattr(state, name))
            if arr.shape != shape:
                raise BoxPushError(f"state.{name} must have shape {shape}, got {arr.shape}")
            cast = np.ascontiguousarray(arr, dtype=dtype)
            if not np.array_equal(cast, arr):
                raise BoxPushError(f"state.{name} holds values that do not fit {np.dtype(dtype).name}")
            arrays.append(cast)
        return arrays[0], arrays[1], arrays[2]

    def _run(
        self, state: EnvState, joint_action: np.ndarray, pairs: np.ndarray, single: bool
    ) -> tuple[np.ndarray, np.ndarray]:
        acts = self._check_action(joint_action)
        agents, boxes, delivered = self._check_state(state)
        bad = write_entities(self._grid, agents, boxes, delivered)
        if bad >= 0:
            if bad < self.n_agents:
                r, c = (int(v) for v in agents[bad])
                raise BoxPushError(f"agent {bad} at (row {r}, column {c}) is off the floor or overlaps another entity")
            b = bad - self.n_agents
            r, c = (int(v) for v in boxes[b])
            raise BoxPushError(f"box {b} at anchor (row {r}, column {c}) is off the floor or overlaps another box")
        out_single = np.full((self.n_agents if single else 0, NUM_ACTIONS, MAX_EFFECT_BOXES), -1, dtype=np.int32)
        out_pairs = np.full((len(pairs), NUM_ACTIONS, NUM_ACTIONS, MAX_EFFECT_BOXES), -1, dtype=np.int32)
        try:
            largest = effects_kernel(
                self._grid, agents, boxes, acts, self.mode is Mode.CLOSE, self._push_cnt, self._able_dir,
                self._move_dir, self._touched, self._claims, pairs, out_single, out_pairs,
            )
        finally:
            erase_entities(self._grid, agents, boxes, delivered)
        k = max(1, largest)
        return np.ascontiguousarray(out_single[..., :k]), np.ascontiguousarray(out_pairs[..., :k])
