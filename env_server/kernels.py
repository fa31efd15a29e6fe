"""Numba kernels of the step rules (docs/ENVIRONMENT.md, "Rules") on an occupancy grid.

Each copy keeps one occupancy grid, int32 [H + 2*PAD, W + 2*PAD]: the map
padded by PAD = 5 cells of wall on every side, so that an 11x11 window around
any agent can be read without bounds checks. A cell holds

- ``WALL`` (-2) for walls and padding, ``EMPTY`` (-1) for free floor,
- ``i`` (>= 0) for agent i,
- ``BOX_BASE - b`` (<= -3) for every cell of undelivered box b.

Positions (agent cells, box anchors) are int16 map coordinates; the grid is
indexed at position + PAD. The grid is updated incrementally, so one step of
one copy costs O(N + M) and never touches all H*W cells.

Fixed dtypes keep the number of compiled specialisations at one per kernel:
positions int16, actions int8, grids int32, flags bool, scratch as documented
in ``env_server.core``.
"""

from __future__ import annotations

import numba
import numpy as np

from env_server.constants import WINDOW

PAD = WINDOW // 2
"""Wall padding around the map in the occupancy grid."""
EMPTY = -1
"""Occupancy code of free floor."""
WALL = -2
"""Occupancy code of walls and padding."""
BOX_BASE = -3
"""Box b is stored as BOX_BASE - b."""

DR = (0, -1, 1, 0, 0)
"""Row delta of each action (0 stay, 1 up, 2 down, 3 left, 4 right)."""
DC = (0, 0, 0, -1, 1)
"""Column delta of each action."""

_STAY = 0
_MOVE = 1
_PENDING = 2  # target checked against the start grid, conflicts not yet
_FOLLOW = 3  # target holds another agent: moves iff that agent moves
_VISITING = 4  # on the chain being walked (a revisit is a cycle)


@numba.njit(cache=True, inline="always")
def entering_cells(r: int, c: int, k: int) -> tuple[int, int, int, int]:
    """The two cells a box at padded anchor (r, c) enters when pushed in direction k = action - 1."""
    if k == 0:
        return r - 1, c, r - 1, c + 1
    if k == 1:
        return r + 2, c, r + 2, c + 1
    if k == 2:
        return r, c - 1, r + 1, c - 1
    return r, c + 2, r + 1, c + 2


@numba.njit(cache=True, inline="always")
def pushed_box(occ: np.ndarray, eo: int, r: int, c: int, a: int) -> int:
    """Box that an agent at map cell (r, c) of grid ``occ[eo]`` pushes with action ``a``, or -1.

    Moving in direction d into a box's footprint is only possible from one of
    the two pusher cells of (box, d), so "pushes b in d" is exactly "targets a
    cell of b".
    """
    if a == 0:
        return -1
    v = occ[eo, r + PAD + DR[a], c + PAD + DC[a]]
    return BOX_BASE - v if v <= BOX_BASE else -1


@numba.njit(cache=True, inline="always")
def able_direction(occ: np.ndarray, eo: int, r: int, c: int, counts: np.ndarray, row: int, close: bool) -> int:
    """Direction index k a box at map anchor (r, c) would move in before box-vs-box conflicts, or -1.

    ``counts[row]`` int8 [4]: push attempts per direction. The box needs
    attempts in exactly one direction, two pushers (close mode) or one
    (normal mode), and both cells it enters free at the start of the step.
    """
    k = -1
    for kk in range(4):
        if counts[row, kk] > 0:
            if k >= 0:
                return -1
            k = kk
    if k < 0 or (close and counts[row, k] < 2):
        return -1
    r1, c1, r2, c2 = entering_cells(r + PAD, c + PAD, k)
    if occ[eo, r1, c1] != EMPTY or occ[eo, r2, c2] != EMPTY:
        return -1
    return k


# The kernels below take batched arrays plus the index of the copy to work on
# (``eo`` into the grids, ``ea`` into positions and actions) rather than
# per-copy views: a view costs a reference-count update, which in a loop over
# thousands of small copies costs more than the rules themselves.


@numba.njit(cache=True)
def box_phase(
    occ: np.ndarray,
    eo: int,
    apos: np.ndarray,
    bpos: np.ndarray,
    acts: np.ndarray,
    ea: int,
    close: bool,
    push_cnt: np.ndarray,
    able_dir: np.ndarray,
    move_dir: np.ndarray,
    touched: np.ndarray,
    claims: np.ndarray,
) -> tuple[int, int]:
    """Rules 1-3 for copy (eo, ea) against its start-of-step grid.

    Fills, for the ``n_touched`` boxes listed in ``touched`` (those with a push
    attempt), ``push_cnt`` [M, 4], ``able_dir`` [M] (direction before
    conflicts) and ``move_dir`` [M] (direction the box moves, -1 = stays), and
    ``claims`` [Hp, Wp] (how many able boxes enter each cell). The caller
    clears them with ``clear_claims`` and ``clear_box_phase``. Returns
    (n_touched, number of single push attempts in close mode).
    """
    nt = 0
    for i in range(apos.shape[1]):
        a = acts[ea, i]
        b = pushed_box(occ, eo, apos[ea, i, 0], apos[ea, i, 1], a)
        if b < 0:
            continue
        if push_cnt[b, 0] == 0 and push_cnt[b, 1] == 0 and push_cnt[b, 2] == 0 and push_cnt[b, 3] == 0:
            touched[nt] = b
            nt += 1
        push_cnt[b, a - 1] += 1
    n_single = 0
    for t in range(nt):
        b = touched[t]
        if close:
            for kk in range(4):
                if push_cnt[b, kk] == 1:
                    n_single += 1
        r = bpos[ea, b, 0]
        c = bpos[ea, b, 1]
        k = able_direction(occ, eo, r, c, push_cnt, b, close)
        if k >= 0:
            able_dir[b] = k
            r1, c1, r2, c2 = entering_cells(r + PAD, c + PAD, k)
            claims[r1, c1] += 1
            claims[r2, c2] += 1
    # One pass settles box-vs-box conflicts: a cancelled box stays put, and its
    # own cells were nobody's target (targets had to be free of boxes).
    for t in range(nt):
        b = touched[t]
        k = able_dir[b]
        if k >= 0:
            r1, c1, r2, c2 = entering_cells(bpos[ea, b, 0] + PAD, bpos[ea, b, 1] + PAD, k)
            if claims[r1, c1] == 1 and claims[r2, c2] == 1:
                move_dir[b] = k
    return nt, n_single


@numba.njit(cache=True)
def clear_claims(bpos: np.ndarray, ea: int, nt: int, touched: np.ndarray, able_dir: np.ndarray, claims: np.ndarray) -> None:
    """Zero the cells ``box_phase`` counted in ``claims`` (box anchors still at the start of the step)."""
    for t in range(nt):
        b = touched[t]
        k = able_dir[b]
        if k >= 0:
            r1, c1, r2, c2 = entering_cells(bpos[ea, b, 0] + PAD, bpos[ea, b, 1] + PAD, k)
            claims[r1, c1] = 0
            claims[r2, c2] = 0


@numba.njit(cache=True)
def clear_box_phase(nt: int, touched: np.ndarray, push_cnt: np.ndarray, able_dir: np.ndarray, move_dir: np.ndarray) -> None:
    """Return the per-box scratch of ``box_phase`` to its rest state (zeros and -1)."""
    for t in range(nt):
        b = touched[t]
        for kk in range(4):
            push_cnt[b, kk] = 0
        able_dir[b] = -1
        move_dir[b] = -1


@numba.njit(cache=True, inline="always")
def _set_footprint(occ: np.ndarray, eo: int, r: int, c: int, code: int) -> None:
    occ[eo, r, c] = code
    occ[eo, r, c + 1] = code
    occ[eo, r + 1, c] = code
    occ[eo, r + 1, c + 1] = code


@numba.njit(cache=True)
def step_copy(
    occ: np.ndarray,
    eo: int,
    apos: np.ndarray,
    bpos: np.ndarray,
    delivered: np.ndarray,
    acts: np.ndarray,
    ea: int,
    close: bool,
    potential: np.ndarray,
    push_cnt: np.ndarray,
    able_dir: np.ndarray,
    move_dir: np.ndarray,
    touched: np.ndarray,
    counts: np.ndarray,
    status: np.ndarray,
    follow: np.ndarray,
    target: np.ndarray,
    stack: np.ndarray,
) -> tuple[float, int]:
    """One step of one copy, in place. Returns (team reward, boxes delivered this step).

    Grid ``occ[eo]`` (occ int32 [*, Hp, Wp]); positions and actions at index
    ``ea`` of apos int16 [*, N, 2], bpos int16 [*, M, 2], delivered bool [*, M],
    acts int8 [*, N] (already validated); potential int32 [H, W]; ``counts``
    uint8 [Hp, Wp] all zero; per-box scratch as in ``box_phase``, per-agent
    scratch status int8 [N], follow int32 [N], target int64 [N], stack int32 [N].
    """
    n = apos.shape[1]
    wp = occ.shape[2]
    nt, n_single = box_phase(occ, eo, apos, bpos, acts, ea, close, push_cnt, able_dir, move_dir, touched, counts)
    clear_claims(bpos, ea, nt, touched, able_dir, counts)

    # Rule 5, first pass, against the start grid: stay, push, wall, box.
    for i in range(n):
        a = acts[ea, i]
        target[i] = -1
        if a == 0:
            status[i] = _STAY
            continue
        tr = apos[ea, i, 0] + PAD + DR[a]
        tc = apos[ea, i, 1] + PAD + DC[a]
        v = occ[eo, tr, tc]
        if v <= BOX_BASE:
            # A pusher moves with its box (rule 4); any other move into a box stays.
            status[i] = _MOVE if move_dir[BOX_BASE - v] == a - 1 else _STAY
        elif v == WALL:
            status[i] = _STAY
        else:
            status[i] = _PENDING
            target[i] = tr * wp + tc
            counts[tr, tc] += 1

    # Boxes move on the grid now, so that their new cells block agents (a box at the end of the step).
    for t in range(nt):
        b = touched[t]
        if move_dir[b] >= 0:
            _set_footprint(occ, eo, bpos[ea, b, 0] + PAD, bpos[ea, b, 1] + PAD, EMPTY)
    for t in range(nt):
        b = touched[t]
        k = move_dir[b]
        if k >= 0:
            _set_footprint(occ, eo, bpos[ea, b, 0] + PAD + DR[k + 1], bpos[ea, b, 1] + PAD + DC[k + 1], BOX_BASE - b)

    # Second pass: shared targets, cells a box entered, free cells, follows.
    for i in range(n):
        if status[i] != _PENDING:
            continue
        cell = target[i]
        tr = cell // wp
        tc = cell - tr * wp
        v = occ[eo, tr, tc]
        if counts[tr, tc] >= 2:
            status[i] = _STAY
        elif v == EMPTY:
            status[i] = _MOVE
        elif v >= 0:
            status[i] = _FOLLOW
            follow[i] = v
        else:
            status[i] = _STAY
    for i in range(n):
        if target[i] >= 0:
            tr = target[i] // wp
            counts[tr, target[i] - tr * wp] = 0

    # Follow chains: every cell is the target of at most one follower, so the
    # chains are simple paths ending at a decided agent or closing into a cycle.
    for i in range(n):
        if status[i] != _FOLLOW:
            continue
        depth = 0
        j = i
        while status[j] == _FOLLOW:
            status[j] = _VISITING
            stack[depth] = j
            depth += 1
            j = follow[j]
        outcome = _MOVE if status[j] == _MOVE else _STAY
        for s in range(depth):
            status[stack[s]] = outcome

    for i in range(n):
        if status[i] == _MOVE:
            occ[eo, apos[ea, i, 0] + PAD, apos[ea, i, 1] + PAD] = EMPTY
    for i in range(n):
        if status[i] == _MOVE:
            a = acts[ea, i]
            apos[ea, i, 0] += DR[a]
            apos[ea, i, 1] += DC[a]
            occ[eo, apos[ea, i, 0] + PAD, apos[ea, i, 1] + PAD] = i

    # Rules 6-7: potential change, delivery and removal.
    reward = -0.5 * n_single
    n_delivered = 0
    for t in range(nt):
        b = touched[t]
        k = move_dir[b]
        if k < 0:
            continue
        r0 = bpos[ea, b, 0]
        c0 = bpos[ea, b, 1]
        r1 = r0 + DR[k + 1]
        c1 = c0 + DC[k + 1]
        p0 = potential[r0, c0]
        p1 = potential[r1, c1]
        if p1 < p0:
            reward += 1.0
        elif p1 > p0:
            reward -= 0.2
        bpos[ea, b, 0] = r1
        bpos[ea, b, 1] = c1
        if p1 == 0:
            delivered[ea, b] = True
            reward += 10.0
            n_delivered += 1
            _set_footprint(occ, eo, r1 + PAD, c1 + PAD, EMPTY)
    clear_box_phase(nt, touched, push_cnt, able_dir, move_dir)
    return reward, n_delivered


@numba.njit(cache=True)
def first_bad_action(actions: np.ndarray) -> int:
    """Index of the first action outside 0..4 in a flat int8 array, or -1."""
    for i in range(actions.shape[0]):
        if actions[i] < 0 or actions[i] > 4:
            return i
    return -1


@numba.njit(cache=True)
def step_batch(
    occ: np.ndarray,
    agent_pos: np.ndarray,
    box_pos: np.ndarray,
    delivered: np.ndarray,
    last_action: np.ndarray,
    t: np.ndarray,
    n_left: np.ndarray,
    actions: np.ndarray,
    close: bool,
    potential: np.ndarray,
    push_cnt: np.ndarray,
    able_dir: np.ndarray,
    move_dir: np.ndarray,
    touched: np.ndarray,
    counts: np.ndarray,
    status: np.ndarray,
    follow: np.ndarray,
    target: np.ndarray,
    stack: np.ndarray,
    reward: np.ndarray,
) -> None:
    """Step E copies in place: occ int32 [E, Hp, Wp], agent_pos int16 [E, N, 2],
    box_pos int16 [E, M, 2], delivered bool [E, M], last_action int8 [E, N],
    t int32 [E], n_left int32 [E] (boxes not yet delivered), actions int8 [E, N]
    (validated), reward float32 [E] (output). Scratch is shared by the copies."""
    for e in range(actions.shape[0]):
        r, nd = step_copy(
            occ, e, agent_pos, box_pos, delivered, actions, e, close, potential,
            push_cnt, able_dir, move_dir, touched, counts, status, follow, target, stack,
        )
        reward[e] = r
        n_left[e] -= nd
        t[e] += 1
        for i in range(actions.shape[1]):
            last_action[e, i] = actions[e, i]


@numba.njit(cache=True)
def write_entities(occ: np.ndarray, eo: int, apos: np.ndarray, bpos: np.ndarray, delivered: np.ndarray) -> int:
    """Write agents apos int16 [N, 2] and undelivered boxes bpos int16 [M, 2] onto
    ``occ[eo]``, which holds no entities.

    Returns -1, or the first entity that would land off the floor or on
    another entity (agent i as i, box b as N + b); then the grid is left as it was.
    """
    n = apos.shape[0]
    hp = occ.shape[1]
    wp = occ.shape[2]
    bad = -1
    nb = 0
    for b in range(bpos.shape[0]):
        if delivered[b]:
            continue
        r = bpos[b, 0] + PAD
        c = bpos[b, 1] + PAD
        if r < PAD or c < PAD or r + 2 > hp - PAD or c + 2 > wp - PAD or (
            occ[eo, r, c] != EMPTY or occ[eo, r, c + 1] != EMPTY
            or occ[eo, r + 1, c] != EMPTY or occ[eo, r + 1, c + 1] != EMPTY
        ):
            bad = n + b
            break
        _set_footprint(occ, eo, r, c, BOX_BASE - b)
        nb = b + 1
    na = 0
    if bad < 0:
        for i in range(n):
            r = apos[i, 0] + PAD
            c = apos[i, 1] + PAD
            if r < PAD or c < PAD or r >= hp - PAD or c >= wp - PAD or occ[eo, r, c] != EMPTY:
                bad = i
                break
            occ[eo, r, c] = i
            na = i + 1
    if bad >= 0:
        erase_entities(occ, eo, apos[:na], bpos[:nb], delivered[:nb])
    return bad


@numba.njit(cache=True)
def erase_entities(occ: np.ndarray, eo: int, apos: np.ndarray, bpos: np.ndarray, delivered: np.ndarray) -> None:
    """Turn the cells of agents apos [N, 2] and undelivered boxes bpos [M, 2] on ``occ[eo]`` back into free floor."""
    for i in range(apos.shape[0]):
        occ[eo, apos[i, 0] + PAD, apos[i, 1] + PAD] = EMPTY
    for b in range(bpos.shape[0]):
        if not delivered[b]:
            _set_footprint(occ, eo, bpos[b, 0] + PAD, bpos[b, 1] + PAD, EMPTY)


@numba.njit(cache=True)
def branch_kernel(
    occ: np.ndarray,
    apos0: np.ndarray,
    bpos0: np.ndarray,
    delivered0: np.ndarray,
    joint_actions: np.ndarray,
    close: bool,
    potential: np.ndarray,
    push_cnt: np.ndarray,
    able_dir: np.ndarray,
    move_dir: np.ndarray,
    touched: np.ndarray,
    counts: np.ndarray,
    status: np.ndarray,
    follow: np.ndarray,
    target: np.ndarray,
    stack: np.ndarray,
    out_apos: np.ndarray,
    out_bpos: np.ndarray,
    out_delivered: np.ndarray,
    out_reward: np.ndarray,
) -> None:
    """Step B branches of one state (apos0 [N, 2], bpos0 [M, 2], delivered0 [M]) under
    joint_actions int8 [B, N], one after the other on the single entity-free grid
    occ int32 [1, Hp, Wp]. Outputs have leading B."""
    for b in range(joint_actions.shape[0]):
        out_apos[b] = apos0
        out_bpos[b] = bpos0
        out_delivered[b] = delivered0
        write_entities(occ, 0, apos0, bpos0, delivered0)
        r, _ = step_copy(
            occ, 0, out_apos, out_bpos, out_delivered, joint_actions, b, close, potential,
            push_cnt, able_dir, move_dir, touched, counts, status, follow, target, stack,
        )
        out_reward[b] = r
        erase_entities(occ, 0, out_apos[b], out_bpos[b], out_delivered[b])
