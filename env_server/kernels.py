"""Numba kernels of the step rules (docs/ENVIRONMENT.md, "Rules") on the occupancy grids.

The grids and their encoding are described in ``env_server.grid``. A step of
E copies is ``box_phase`` (rules 1-3: push attempts, box moves, single-push
penalty) then ``agent_phase`` (rules 4-7: agents, delivery, reward) then
``finish_step`` (episode counters), each one call over every copy, so one
step of one copy costs O(N + M).

Fixed dtypes keep the number of compiled specialisations at one per kernel:
positions int16, actions int8, grids int32 / uint8, flags bool, scratch as
allocated by ``Scratch``.

Why the kernels loop over copies themselves and take batched arrays with
copy indices instead of calling a per-copy function with per-copy views: in
numba every array that crosses a (non-trivial) function call or becomes a
view costs reference-count updates, about 20 ns each; with thousands of
small copies (4 agents each) that cost more than the rules themselves. Only
tiny loop-free helpers are called per agent, and they are inlined. The big
kernels are called from Python one after the other rather than from a numba
driver, so each is compiled once (a numba caller re-optimises its callees
with it, which doubled the cold compile time of the suite).
"""

from __future__ import annotations

import numba
import numpy as np

from env_server.grid import BOX_BASE, DC, DR, EMPTY, PAD, WALL, set_agent, set_box


class Scratch:
    """Working memory of the step kernels for K copies at once, at rest between calls (zeros / -1)."""

    def __init__(self, n_copies: int, n_agents: int, n_boxes: int, grid_shape: tuple[int, int]) -> None:
        k = n_copies
        self.push_cnt = np.zeros((k, n_boxes, 4), dtype=np.int8)  # [K, M, 4] push attempts per direction
        self.able_dir = np.full((k, n_boxes), -1, dtype=np.int8)  # [K, M]
        self.move_dir = np.full((k, n_boxes), -1, dtype=np.int8)  # [K, M]
        self.touched = np.zeros((k, n_agents), dtype=np.int32)  # [K, N] boxes with a push attempt
        self.n_touched = np.zeros(k, dtype=np.int32)  # [K]
        self.n_single = np.zeros(k, dtype=np.int32)  # [K]
        self.counts = np.zeros(grid_shape, dtype=np.uint8)  # [Hp, Wp] box claims, then agent targets
        self.status = np.zeros(n_agents, dtype=np.int8)  # [N]
        self.follow = np.zeros(n_agents, dtype=np.int32)  # [N]
        self.counted = np.zeros(n_agents, dtype=np.bool_)  # [N]
        self.stack = np.zeros(n_agents, dtype=np.int32)  # [N]

    @property
    def box_args(self) -> tuple[np.ndarray, ...]:
        """The scratch arguments of ``box_phase``."""
        return (self.push_cnt, self.able_dir, self.move_dir, self.touched, self.n_touched, self.n_single, self.counts)

    @property
    def agent_args(self) -> tuple[np.ndarray, ...]:
        """The scratch arguments of ``agent_phase``."""
        return (*self.box_args, self.status, self.follow, self.counted, self.stack)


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
def able_direction(occ: np.ndarray, eo: int, r: int, c: int, counts: np.ndarray, s: int, b: int, close: bool) -> int:
    """Direction index k a box at map anchor (r, c) of grid ``occ[eo]`` would move in
    before box-vs-box conflicts, or -1.

    ``counts[s, b]`` int8 [4]: push attempts per direction. The box needs
    attempts in exactly one direction, two pushers (close mode) or one
    (normal mode), and both cells it enters free at the start of the step.
    """
    n_dirs = (counts[s, b, 0] > 0) + (counts[s, b, 1] > 0) + (counts[s, b, 2] > 0) + (counts[s, b, 3] > 0)
    if n_dirs != 1:
        return -1
    k = 0 if counts[s, b, 0] > 0 else 1 if counts[s, b, 1] > 0 else 2 if counts[s, b, 2] > 0 else 3
    if close and counts[s, b, k] < 2:
        return -1
    r1, c1, r2, c2 = entering_cells(r + PAD, c + PAD, k)
    if occ[eo, r1, c1] != EMPTY or occ[eo, r2, c2] != EMPTY:
        return -1
    return k


@numba.njit(cache=True)
def box_phase(
    occ: np.ndarray,
    apos: np.ndarray,
    bpos: np.ndarray,
    acts: np.ndarray,
    e0: int,
    e1: int,
    close: bool,
    push_cnt: np.ndarray,
    able_dir: np.ndarray,
    move_dir: np.ndarray,
    touched: np.ndarray,
    n_touched: np.ndarray,
    n_single: np.ndarray,
    claims: np.ndarray,
) -> None:
    """Rules 1-3 (push attempts, box moves, single pushes) of copies e in [e0, e1).

    Copy e has grid occ[e - e0] (occ int32 [K, Hp, Wp]), agents apos int16 [*, N, 2],
    boxes bpos int16 [*, M, 2] and actions acts int8 [*, N] at index e. Writes the
    per-copy scratch at s = e - e0: touched int32 [K, N] (its first n_touched[s]
    entries are the boxes with a push attempt), push_cnt int8 [K, M, 4]
    (attempts per direction), able_dir int8 [K, M] (direction before box-vs-box
    conflicts), move_dir int8 [K, M] (direction the box moves, -1 = stays),
    n_single int32 [K] (single push attempts, close mode). ``agent_phase``
    (or the counterfactual kernel) clears it. claims uint8 [Hp, Wp] is zero
    before and after.
    """
    for e in range(e0, e1):
        s = e - e0
        nt = 0
        for i in range(apos.shape[1]):
            a = acts[e, i]
            b = pushed_box(occ, s, apos[e, i, 0], apos[e, i, 1], a)
            if b < 0:
                continue
            if push_cnt[s, b, 0] == 0 and push_cnt[s, b, 1] == 0 and push_cnt[s, b, 2] == 0 and push_cnt[s, b, 3] == 0:
                touched[s, nt] = b
                nt += 1
            push_cnt[s, b, a - 1] += 1
        singles = 0
        for t in range(nt):
            b = touched[s, t]
            if close:
                for kk in range(4):
                    singles += push_cnt[s, b, kk] == 1
            k = able_direction(occ, s, bpos[e, b, 0], bpos[e, b, 1], push_cnt, s, b, close)
            if k >= 0:
                able_dir[s, b] = k
                r1, c1, r2, c2 = entering_cells(bpos[e, b, 0] + PAD, bpos[e, b, 1] + PAD, k)
                claims[r1, c1] += 1
                claims[r2, c2] += 1
        # One pass settles box-vs-box conflicts: a cancelled box stays put, and its
        # own cells were nobody's target (targets had to be free of boxes).
        for t in range(nt):
            b = touched[s, t]
            k = able_dir[s, b]
            if k >= 0:
                r1, c1, r2, c2 = entering_cells(bpos[e, b, 0] + PAD, bpos[e, b, 1] + PAD, k)
                if claims[r1, c1] == 1 and claims[r2, c2] == 1:
                    move_dir[s, b] = k
        for t in range(nt):
            b = touched[s, t]
            k = able_dir[s, b]
            if k >= 0:
                r1, c1, r2, c2 = entering_cells(bpos[e, b, 0] + PAD, bpos[e, b, 1] + PAD, k)
                claims[r1, c1] = 0
                claims[r2, c2] = 0
        n_touched[s] = nt
        n_single[s] = singles


@numba.njit(cache=True)
def agent_phase(
    occ: np.ndarray,
    agent_cells: np.ndarray,
    box_cells: np.ndarray,
    apos: np.ndarray,
    bpos: np.ndarray,
    delivered: np.ndarray,
    acts: np.ndarray,
    e0: int,
    e1: int,
    potential: np.ndarray,
    push_cnt: np.ndarray,
    able_dir: np.ndarray,
    move_dir: np.ndarray,
    touched: np.ndarray,
    n_touched: np.ndarray,
    n_single: np.ndarray,
    counts: np.ndarray,
    status: np.ndarray,
    follow: np.ndarray,
    counted: np.ndarray,
    stack: np.ndarray,
    reward: np.ndarray,
    n_delivered: np.ndarray,
) -> None:
    """Rules 4-7 (agent moves, delivery, reward) of copies e in [e0, e1), after ``box_phase``.

    Arrays as in ``box_phase``, plus the mirrors agent_cells and box_cells
    uint8 [K, Hp, Wp] of the grids, delivered bool [*, M] and potential int32
    [H, W]; per-agent scratch status int8 [N], follow int32 [N], counted bool
    [N] (the agent's target is counted in ``counts``), stack int32 [N] and
    counts uint8 [Hp, Wp] (zero before and after).
    Outputs reward float32 [*] and n_delivered int32 [*] (boxes delivered this
    step) at index e. Clears the per-copy scratch of ``box_phase``.
    """
    n = apos.shape[1]
    for e in range(e0, e1):
        s = e - e0
        nt = n_touched[s]

        # Rule 5, first pass, against the start grid: stay, push, wall, box.
        for i in range(n):
            a = acts[e, i]
            counted[i] = False
            if a == 0:
                status[i] = _STAY
                continue
            tr = apos[e, i, 0] + PAD + DR[a]
            tc = apos[e, i, 1] + PAD + DC[a]
            v = occ[s, tr, tc]
            if v <= BOX_BASE:
                # A pusher moves with its box (rule 4); any other move into a box stays.
                status[i] = _MOVE if move_dir[s, BOX_BASE - v] == a - 1 else _STAY
            elif v == WALL:
                status[i] = _STAY
            else:
                status[i] = _PENDING
                counted[i] = True
                counts[tr, tc] += 1

        # Boxes move on the grid now, so that their new cells block agents (a box at the end of the step).
        for t in range(nt):
            b = touched[s, t]
            if move_dir[s, b] >= 0:
                set_box(occ, box_cells, s, bpos[e, b, 0] + PAD, bpos[e, b, 1] + PAD, EMPTY)
        for t in range(nt):
            b = touched[s, t]
            k = move_dir[s, b]
            if k >= 0:
                set_box(occ, box_cells, s, bpos[e, b, 0] + PAD + DR[k + 1], bpos[e, b, 1] + PAD + DC[k + 1],
                         BOX_BASE - b)

        # Second pass: shared targets, cells a box entered, free cells, follows.
        for i in range(n):
            if status[i] != _PENDING:
                continue
            a = acts[e, i]
            tr = apos[e, i, 0] + PAD + DR[a]
            tc = apos[e, i, 1] + PAD + DC[a]
            v = occ[s, tr, tc]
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
            if counted[i]:
                a = acts[e, i]
                counts[apos[e, i, 0] + PAD + DR[a], apos[e, i, 1] + PAD + DC[a]] = 0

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
            for d in range(depth):
                status[stack[d]] = outcome

        for i in range(n):
            if status[i] == _MOVE:
                set_agent(occ, agent_cells, s, apos[e, i, 0] + PAD, apos[e, i, 1] + PAD, EMPTY)
        for i in range(n):
            if status[i] == _MOVE:
                a = acts[e, i]
                apos[e, i, 0] += DR[a]
                apos[e, i, 1] += DC[a]
                set_agent(occ, agent_cells, s, apos[e, i, 0] + PAD, apos[e, i, 1] + PAD, i)

        # Rules 6-7: potential change, delivery and removal; then clear the box scratch.
        total = 0.0 - 0.5 * n_single[s]  # 0.0 - 0.0 is +0.0, where -0.5 * 0 would print as -0.0
        nd = 0
        for t in range(nt):
            b = touched[s, t]
            k = move_dir[s, b]
            push_cnt[s, b, 0] = 0
            push_cnt[s, b, 1] = 0
            push_cnt[s, b, 2] = 0
            push_cnt[s, b, 3] = 0
            able_dir[s, b] = -1
            move_dir[s, b] = -1
            if k < 0:
                continue
            r0 = bpos[e, b, 0]
            c0 = bpos[e, b, 1]
            r1 = r0 + DR[k + 1]
            c1 = c0 + DC[k + 1]
            p0 = potential[r0, c0]
            p1 = potential[r1, c1]
            if p1 < p0:
                total += 1.0
            elif p1 > p0:
                total -= 0.2
            bpos[e, b, 0] = r1
            bpos[e, b, 1] = c1
            if p1 == 0:
                delivered[e, b] = True
                total += 10.0
                nd += 1
                set_box(occ, box_cells, s, r1 + PAD, c1 + PAD, EMPTY)
        reward[e] = total
        n_delivered[e] = nd


@numba.njit(cache=True)
def first_bad_action(actions: np.ndarray) -> int:
    """Index of the first action outside 0..4 in a flat int8 array, or -1."""
    for i in range(actions.shape[0]):
        if actions[i] < 0 or actions[i] > 4:
            return i
    return -1


@numba.njit(cache=True)
def finish_step(
    t: np.ndarray,
    n_left: np.ndarray,
    n_delivered: np.ndarray,
    last_action: np.ndarray,
    actions: np.ndarray,
    max_steps: int,
    n_boxes: int,
    terminated: np.ndarray,
    truncated: np.ndarray,
    success: np.ndarray,
    reach_rate: np.ndarray,
    steps: np.ndarray,
) -> int:
    """Episode bookkeeping after a step of E copies; returns how many copies ended.

    Updates t, n_left int32 [E] (by n_delivered int32 [E]) and last_action :=
    actions int8 [E, N]; fills terminated, truncated, success bool [E],
    reach_rate float32 [E] and steps int32 [E].
    """
    n_done = 0
    for e in range(actions.shape[0]):
        t[e] += 1
        n_left[e] -= n_delivered[e]
        for i in range(actions.shape[1]):
            last_action[e, i] = actions[e, i]
        terminated[e] = n_left[e] == 0
        success[e] = terminated[e]
        truncated[e] = t[e] >= max_steps
        reach_rate[e] = 1.0 - n_left[e] / n_boxes
        steps[e] = t[e]
        n_done += terminated[e] or truncated[e]
    return n_done
