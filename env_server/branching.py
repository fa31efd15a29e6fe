"""Branches and counterfactuals of a state, off the live copies (DESIGN.md 3.3, docs/INTERFACES.md "Core").

``BranchEngine`` owns entity-free occupancy grids and kernel scratch of its
own (made on first use), so that asking "what if" never touches a core's live
copies. It answers three kinds of question about a state and a joint action,
all with the step kernels of ``env_server.kernels`` and the grid writers of
``env_server.grid``:

- ``branch``: the next states of B copies of the state, each under its own
  joint action (K grids at a time, K set by ``_BRANCH_GRID_BYTES``);
- ``counterfactual`` / ``counterfactual_pairs``: the S_env distance of every
  single deviation (u_i := u') or joint deviation of a pair;
- ``effects``: which boxes each of those deviations changes;

the last two, and ``sweep`` (both at once, for the probe), from one run of
the box rules and one call of ``env_server.counterfactual.sweep_kernel``.

``BoxPushCore`` delegates its ``branch`` and ``counterfactual*`` methods here;
``env_server.effects.EffectSweep`` is an engine built from a layout alone.
Not thread-safe (one set of grids).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from env_server import grid, kernels
from env_server.checks import check_actions, check_pairs, check_state, describe_bad_entity
from env_server.constants import NUM_ACTIONS, Mode, parse_mode
from env_server.counterfactual import MAX_EFFECT_BOXES, sweep_kernel
from env_server.errors import BoxPushError
from env_server.layout import Layout
from env_server.potential import box_potential
from env_server.state import BranchResult, EnvState

__all__ = ["BranchEngine", "CounterfactualSweep"]

_BRANCH_GRID_BYTES = 8 << 20
"""Memory for the entity-free grids on which ``branch`` steps its branches, K at a time."""

_NO_PAIRS = np.zeros((0, 2), dtype=np.int64)


@dataclass(frozen=True)
class CounterfactualSweep:
    """Every single deviation of every agent and every joint deviation of the given pairs, of one state.

    Effect sets are padded int32 arrays, ids ascending, -1 padding; their last
    axis K is the largest set of the call (at least 1, at most MAX_EFFECT_BOXES).
    """

    delta: np.ndarray
    """float32 [N, 5]: delta_i(u') = ||S_env'(u_i := u') - S_env'(U)||_2 (0 at u' = u_i)."""
    single: np.ndarray
    """int32 [N, 5, K]: E_i(u'), the boxes whose next state u_i := u' changes (empty at u' = u_i)."""
    joint: np.ndarray
    """int32 [P, 5, 5, K]: the boxes the joint deviation (u_i', u_j') of each pair changes."""


class BranchEngine:
    """Branches, counterfactual distances and effect sets of states of one layout (module docstring)."""

    def __init__(
        self, layout: Layout, mode: Mode | str = Mode.CLOSE, potential: np.ndarray | None = None,
        empty: np.ndarray | None = None,
    ) -> None:
        """potential int32 [H, W] and the entity-free grid ``empty`` int32 [Hp, Wp] are computed from the
        layout when not given (a core passes its own)."""
        if not isinstance(layout, Layout):
            raise BoxPushError(f"layout must be an env_server.layout.Layout, got {type(layout).__name__}")
        self.layout = layout
        self.mode = parse_mode(mode)
        self.n_agents, self.n_boxes = layout.n_agents, layout.n_boxes
        self.potential = box_potential(layout.walls, layout.goal_mask) if potential is None else potential
        self._empty = grid.empty_grid(layout.walls) if empty is None else empty
        self._grids: grid.Grids | None = None
        self._scratch: kernels.Scratch | None = None

    # ------------------------------------------------------------------ questions

    def branch(self, state: EnvState, joint_actions: np.ndarray) -> BranchResult:
        """Step B branches of ``state``, branch b under joint_actions[b] (int [B, N])."""
        acts = np.asarray(joint_actions)
        if acts.ndim != 2:
            raise BoxPushError(f"joint_actions must have shape (B, {self.n_agents}), got {acts.shape}")
        acts = check_actions(acts, (acts.shape[0], self.n_agents))
        grids, scratch = self._memory()
        agents, boxes, delivered = self._checked_on_grid(state)
        grid.erase_entities(*grids.args, 0, agents, boxes, delivered)
        b = acts.shape[0]
        out = BranchResult(
            agent_pos=np.empty((b, self.n_agents, 2), dtype=np.int16),
            box_pos=np.empty((b, self.n_boxes, 2), dtype=np.int16),
            delivered=np.empty((b, self.n_boxes), dtype=np.bool_),
            reward=np.empty(b, dtype=np.float32),
        )
        n_delivered = np.empty(b, dtype=np.int32)
        close = self.mode is Mode.CLOSE
        chunk = grids.occ.shape[0]
        for e0 in range(0, b, chunk):
            e1 = min(b, e0 + chunk)
            grid.load_branches(
                *grids.args, agents, boxes, delivered, e0, e1, out.agent_pos, out.box_pos, out.delivered
            )
            kernels.box_phase(grids.occ, out.agent_pos, out.box_pos, acts, e0, e1, close, *scratch.box_args)
            kernels.agent_phase(
                *grids.args, out.agent_pos, out.box_pos, out.delivered, acts, e0, e1, self.potential,
                *scratch.agent_args, out.reward, n_delivered,
            )
            grid.unload_branches(*grids.args, e0, e1, out.agent_pos, out.box_pos, out.delivered)
        return out

    def counterfactual(self, state: EnvState, joint_action: np.ndarray) -> np.ndarray:
        """float32 [N, 5]: delta_i(u') of every agent and action, computed locally (0 at u' = u_i)."""
        dist, _ = self._sweep(state, joint_action, _NO_PAIRS, self.n_agents, True, False)
        return dist.reshape(self.n_agents, NUM_ACTIONS)

    def counterfactual_pairs(self, state: EnvState, joint_action: np.ndarray, pairs: np.ndarray) -> np.ndarray:
        """float32 [P, 5, 5]: the S_env distance of the joint deviation (u_i', u_j') of each pair (i, j)
        in pairs int [P, 2], computed locally (0 at (u_i, u_j))."""
        p = check_pairs(pairs, self.n_agents)
        dist, _ = self._sweep(state, joint_action, p, 0, True, False)
        return dist.reshape(len(p), NUM_ACTIONS, NUM_ACTIONS)

    def effects(
        self, state: EnvState, joint_action: np.ndarray, pairs: np.ndarray | None = None, single: bool = True
    ) -> tuple[np.ndarray, np.ndarray]:
        """(int32 [N, 5, K] or [0, 5, K] without ``single``, int32 [P, 5, 5, K]): the effect sets of the
        single deviations of every agent and of the joint deviations of pairs int [P, 2] (none by default)."""
        p = _NO_PAIRS if pairs is None else check_pairs(pairs, self.n_agents)
        n_swept = self.n_agents if single else 0
        _, sets = self._sweep(state, joint_action, p, n_swept, False, True)
        return self._split_sets(sets, n_swept, len(p))

    def sweep(self, state: EnvState, joint_action: np.ndarray, pairs: np.ndarray) -> CounterfactualSweep:
        """Distances and effect sets of every single deviation, effect sets of the pairs' joint ones."""
        p = check_pairs(pairs, self.n_agents)
        dist, sets = self._sweep(state, joint_action, p, self.n_agents, True, True)
        single, joint = self._split_sets(sets, self.n_agents, len(p))
        delta = dist[: NUM_ACTIONS * self.n_agents].reshape(self.n_agents, NUM_ACTIONS)
        return CounterfactualSweep(delta=delta, single=single, joint=joint)

    # ------------------------------------------------------------------ internals

    def _memory(self) -> tuple[grid.Grids, kernels.Scratch]:
        if self._grids is None or self._scratch is None:
            chunk = int(np.clip(_BRANCH_GRID_BYTES // (6 * self._empty.size), 1, 256))
            self._grids = grid.Grids(self._empty, chunk)
            self._scratch = kernels.Scratch(chunk, self.n_agents, self.n_boxes, self._empty.shape)
        return self._grids, self._scratch

    def _checked_on_grid(self, state: EnvState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Validate ``state`` by writing it on grid 0; the caller erases it."""
        agents, boxes, delivered, _ = check_state(state, self.n_agents, self.n_boxes)
        grids, _ = self._memory()
        bad = grid.write_entities(*grids.args, 0, agents, boxes, delivered)
        if bad >= 0:
            raise BoxPushError(describe_bad_entity(bad, agents, boxes))
        return agents, boxes, delivered

    def _sweep(
        self, state: EnvState, joint_action: np.ndarray, pairs: np.ndarray, n_swept: int, dist: bool, sets: bool
    ) -> tuple[np.ndarray, np.ndarray]:
        """(float32 [Q] or [0], int32 [Q, K] or [0, K]) for the Q = 5 n_swept + 25 P queries of ``sweep_kernel``."""
        acts = check_actions(joint_action, (self.n_agents,))
        agents, boxes, delivered = self._checked_on_grid(state)
        grids, s = self._memory()
        n_q = NUM_ACTIONS * n_swept + NUM_ACTIONS**2 * len(pairs)
        out_dist = np.empty(n_q if dist else 0, dtype=np.float32)
        out_sets = np.full((n_q if sets else 0, MAX_EFFECT_BOXES), -1, dtype=np.int32)
        try:
            close = self.mode is Mode.CLOSE
            kernels.box_phase(grids.occ, agents[None], boxes[None], acts[None], 0, 1, close, *s.box_args)
            largest = sweep_kernel(
                grids.occ, agents[None], boxes[None], acts[None], close, self.potential,
                s.push_cnt, s.able_dir, s.move_dir, s.touched, s.n_touched, s.counts, n_swept, pairs,
                out_dist, out_sets,
            )
        finally:
            grid.erase_entities(*grids.args, 0, agents, boxes, delivered)
        return out_dist, out_sets[:, : max(1, largest)]

    def _split_sets(self, sets: np.ndarray, n_swept: int, n_pairs: int) -> tuple[np.ndarray, np.ndarray]:
        k = sets.shape[1]
        single = sets[: NUM_ACTIONS * n_swept].reshape(n_swept, NUM_ACTIONS, k)
        joint = sets[NUM_ACTIONS * n_swept :].reshape(n_pairs, NUM_ACTIONS, NUM_ACTIONS, k)
        return np.ascontiguousarray(single), np.ascontiguousarray(joint)
