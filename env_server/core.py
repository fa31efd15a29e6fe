"""``BoxPushCore``: E copies of the box-pushing world stepped at once (docs/INTERFACES.md, "Core").

All arrays are preallocated at construction; a step is three numba calls
over every copy and agent (``env_server.kernels``: the box rules, the agent
rules, the episode counters), an observation one more
(``env_server.window``), whatever E and N.
Each copy keeps an occupancy grid updated in place,
so a step costs O(N + M) per copy. Every copy has its own random generator
(spawned from the core's seed), so a copy's episodes depend only on the seed
and its index. Branches and counterfactuals run on grids of their own
(``env_server.branching``), input checks live in ``env_server.checks``.
A core is not thread-safe.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from env_server import grid, kernels
from env_server.branching import BranchEngine, CounterfactualSweep
from env_server.checks import check_actions, check_int, check_state, describe_bad_entity
from env_server.constants import WINDOW, Mode, parse_mode
from env_server.errors import BoxPushError
from env_server.layout import Layout
from env_server.placement import PlacementSampler
from env_server.potential import box_potential
from env_server.state import BranchResult, EnvState, GlobalState, Observation, StepResult
from env_server.window import best_push_directions, observe_batch

__all__ = ["BoxPushCore", "BranchResult", "CounterfactualSweep", "EnvState", "GlobalState", "Observation",
           "StepResult"]

_PAD = grid.PAD



class BoxPushCore:
    """E copies of one layout, stepped together. See docs/ENVIRONMENT.md for the rules."""

    def __init__(
        self,
        layout: Layout,
        n_envs: int = 1,
        mode: Mode | str = Mode.CLOSE,
        max_steps: int = 500,
        obs_boxes: int = 3,
        seed: int | None = 0,
        auto_reset: bool = False,
        far_boxes: bool = False,
    ) -> None:
        if not isinstance(layout, Layout):
            raise BoxPushError(f"layout must be an env_server.layout.Layout, got {type(layout).__name__}")
        self.mode = parse_mode(mode)
        self.layout = layout
        self.n_envs = check_int("n_envs", n_envs, 1)
        self.max_steps = check_int("max_steps", max_steps, 1)
        self.obs_boxes = check_int("obs_boxes", obs_boxes, 0)
        self.auto_reset = bool(auto_reset)
        if not isinstance(far_boxes, (bool, np.bool_)):
            raise BoxPushError(f"far_boxes must be True or False, got {far_boxes!r}")
        self.far_boxes = bool(far_boxes)
        """Box slots the window leaves free show the nearest boxes beyond it, clamped onto its edge
        (``env_server.window.observe_batch``; docs/INTERFACES.md, "Observation")."""
        if max(layout.height, layout.width) > np.iinfo(np.int16).max - 2 * _PAD:
            raise BoxPushError(f"map of {layout.height}x{layout.width} cells is too large for int16 positions")
        n, m, e = layout.n_agents, layout.n_boxes, self.n_envs

        self.potential = box_potential(layout.walls, layout.goal_mask)  # int32 [H, W]
        self.potential.setflags(write=False)
        self._best_dir = best_push_directions(layout.walls, self.potential)  # int8 [H, W]
        self._best_dir.setflags(write=False)
        self._empty_grid = grid.empty_grid(layout.walls)  # int32 [Hp, Wp]
        self._walls_pad = (self._empty_grid == grid.WALL).astype(np.uint8)  # uint8 [Hp, Wp]
        self._goals_pad = np.zeros(self._empty_grid.shape, dtype=np.uint8)
        self._goals_pad[layout.goals[:, 0] + _PAD, layout.goals[:, 1] + _PAD] = 1
        self._goal_rows = self._goals_pad.any(axis=1).astype(np.uint8)  # uint8 [Hp]: rows holding a goal
        if layout.boxes is not None:
            on_goal = np.flatnonzero(self.potential[layout.boxes[:, 0], layout.boxes[:, 1]] == 0)
            if len(on_goal):
                r, c = layout.boxes[on_goal[0]]
                raise BoxPushError(f"box {on_goal[0]} starts at anchor (row {r}, column {c}) already covering a goal")
        self._sampler = PlacementSampler.from_layout(layout, self.potential)

        self._grids = grid.Grids(self._empty_grid, e)
        self._agent_pos = np.zeros((e, n, 2), dtype=np.int16)
        self._box_pos = np.zeros((e, m, 2), dtype=np.int16)
        self._delivered = np.zeros((e, m), dtype=np.bool_)
        self._last_action = np.zeros((e, n), dtype=np.int8)
        self._t = np.zeros(e, dtype=np.int32)
        self._n_left = np.zeros(e, dtype=np.int32)
        self._reward = np.zeros(e, dtype=np.float32)
        self._n_delivered = np.zeros(e, dtype=np.int32)
        self._scratch = kernels.Scratch(e, n, m, self._empty_grid.shape)
        # branch / counterfactual on grids of their own (made on first use), with this core's rules and map
        self._branches = BranchEngine(layout, self.mode, self.potential, self._empty_grid)
        self._populated = np.zeros(e, dtype=np.bool_)  # whether entities are on copy e's grid
        self._rngs = self._spawn_rngs(seed)
        self.reset()

    # ------------------------------------------------------------------ sizes

    @property
    def n_agents(self) -> int:
        return self.layout.n_agents

    @property
    def n_boxes(self) -> int:
        return self.layout.n_boxes

    @property
    def n_channels(self) -> int:
        """Observation channels C = 3 + 2x."""
        return 3 + 2 * self.obs_boxes

    @property
    def best_push_dir(self) -> np.ndarray:
        """int8 [H, W] (read-only): direction k (action - 1) of each anchor's best push, -1 where none
        (``env_server.window.best_push_directions``; what the observation's box maps show)."""
        return self._best_dir

    @property
    def steps(self) -> np.ndarray:
        """int32 [E] steps taken in each copy's current episode."""
        return self._t.copy()

    def close(self) -> None:
        """Nothing to release (numpy arrays only): here so that the core and ``EnvClient`` share one
        interface, ``env_server.backend.EnvBackend``."""

    # ------------------------------------------------------------------ episodes

    def _spawn_rngs(self, seed: int | None) -> list[np.random.Generator]:
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0):
            raise BoxPushError(f"seed must be a non-negative integer or None, got {seed!r}")
        return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(self.n_envs)]

    def reset(self, seed: int | None = None, env_ids: Sequence[int] | np.ndarray | None = None) -> None:
        """Start new episodes in the copies ``env_ids`` (all by default).

        ``seed`` re-seeds every copy's generator first (only with all copies),
        so ``reset(seed=s)`` gives the same episodes as a core built with ``seed=s``.
        """
        if seed is not None:
            if env_ids is not None:
                raise BoxPushError("reset(seed=...) re-seeds every copy; pass no env_ids with it")
            self._rngs = self._spawn_rngs(seed)
        ids = np.arange(self.n_envs) if env_ids is None else np.asarray(env_ids, dtype=np.int64).reshape(-1)
        if ids.size and (ids.min() < 0 or ids.max() >= self.n_envs):
            raise BoxPushError(f"env_ids hold copy indices outside 0..{self.n_envs - 1}")
        agents, boxes = self._sampler.sample_many([self._rngs[e] for e in ids])
        k, bad = grid.replace_copies(
            *self._grids.args, ids, self._populated, self._agent_pos, self._box_pos, self._delivered, agents, boxes
        )
        if k >= 0:
            raise BoxPushError(describe_bad_entity(bad, agents[k], boxes[k]))
        self._last_action[ids] = 0
        self._t[ids] = 0
        self._n_left[ids] = self.n_boxes

    def _put(
        self, e: int, agents: np.ndarray, boxes: np.ndarray, delivered: np.ndarray, last: np.ndarray, t: int
    ) -> None:
        """Replace copy e's dynamic state, rebuilding its grid in O(N + M)."""
        if self._populated[e]:
            grid.erase_entities(*self._grids.args, e, self._agent_pos[e], self._box_pos[e], self._delivered[e])
            self._populated[e] = False
        bad = grid.write_entities(*self._grids.args, e, agents, boxes, delivered)
        if bad >= 0:
            raise BoxPushError(describe_bad_entity(bad, agents, boxes))
        self._populated[e] = True
        self._agent_pos[e] = agents
        self._box_pos[e] = boxes
        self._delivered[e] = delivered
        self._last_action[e] = last
        self._t[e] = t
        self._n_left[e] = self.n_boxes - int(delivered.sum())

    def _check_env(self, e: int) -> int:
        if not 0 <= e < self.n_envs:
            raise BoxPushError(f"copy index {e} is out of range 0..{self.n_envs - 1}")
        return e

    # ------------------------------------------------------------------ stepping

    def step(self, actions: np.ndarray) -> StepResult:
        """Step every copy under actions int [E, N] in 0..4.

        With ``auto_reset`` a copy whose episode ended starts a new one right
        after the step; without it, the copy keeps stepping (its step count
        keeps growing) until ``reset``.
        """
        acts = check_actions(actions, (self.n_envs, self.n_agents))
        close = self.mode is Mode.CLOSE
        s = self._scratch
        kernels.box_phase(self._grids.occ, self._agent_pos, self._box_pos, acts, 0, self.n_envs, close, *s.box_args)
        kernels.agent_phase(
            *self._grids.args, self._agent_pos, self._box_pos, self._delivered, acts, 0, self.n_envs, self.potential,
            *s.agent_args, self._reward, self._n_delivered,
        )
        e = self.n_envs
        result = StepResult(
            reward=self._reward.copy(),
            terminated=np.empty(e, dtype=np.bool_),
            truncated=np.empty(e, dtype=np.bool_),
            success=np.empty(e, dtype=np.bool_),
            reach_rate=np.empty(e, dtype=np.float32),
            steps=np.empty(e, dtype=np.int32),
        )
        n_done = kernels.finish_step(
            self._t, self._n_left, self._n_delivered, self._last_action, acts, self.max_steps, self.n_boxes,
            result.terminated, result.truncated, result.success, result.reach_rate, result.steps,
        )
        if self.auto_reset and n_done:
            self.reset(env_ids=np.flatnonzero(result.terminated | result.truncated))
        return result

    def observe(self, out: Observation | None = None) -> Observation:
        """Observation of the current state; written into ``out`` when given (no allocation)."""
        e, n, x = self.n_envs, self.n_agents, self.obs_boxes
        if out is None:
            out = Observation(
                grid=np.empty((e, n, self.n_channels, WINDOW, WINDOW), dtype=np.uint8),
                box_mask=np.empty((e, n, x), dtype=np.bool_),
            )
        elif (
            out.grid.shape != (e, n, self.n_channels, WINDOW, WINDOW) or out.grid.dtype != np.uint8
            or out.box_mask.shape != (e, n, x) or out.box_mask.dtype != np.bool_
            or not (out.grid.flags.c_contiguous and out.box_mask.flags.c_contiguous)
        ):
            raise BoxPushError(
                f"observe(out=...) needs C-contiguous grid uint8 {(e, n, self.n_channels, WINDOW, WINDOW)} and "
                f"box_mask bool {(e, n, x)}, got {out.grid.dtype} {out.grid.shape} and "
                f"{out.box_mask.dtype} {out.box_mask.shape}"
            )
        observe_batch(
            *self._grids.args, self._agent_pos, self._box_pos, self._walls_pad, self._goals_pad, self._goal_rows,
            self._best_dir, out.grid, out.box_mask, self._delivered, self.far_boxes,
        )
        return out

    def state(self) -> GlobalState:
        """Global state of every copy (copies of the live arrays)."""
        pot = self.potential[self._box_pos[..., 0], self._box_pos[..., 1]]
        return GlobalState(
            agent_pos=self._agent_pos.copy(),
            last_action=self._last_action.copy(),
            box_pos=self._box_pos.copy(),
            delivered=self._delivered.copy(),
            potential=np.where(self._delivered, 0, pot).astype(np.int32),
            height=self.layout.height,
            width=self.layout.width,
        )

    # ------------------------------------------------------------------ snapshots and branches

    def snapshot(self, e: int) -> EnvState:
        """Copy of copy e's dynamic state."""
        e = self._check_env(e)
        return EnvState(
            agent_pos=self._agent_pos[e].copy(),
            box_pos=self._box_pos[e].copy(),
            delivered=self._delivered[e].copy(),
            last_action=self._last_action[e].copy(),
            t=int(self._t[e]),
        )

    def restore(self, e: int, state: EnvState) -> None:
        """Set copy e to ``state`` (validated: shapes, entities on free floor, no overlap)."""
        e = self._check_env(e)
        agents, boxes, delivered, last = check_state(state, self.n_agents, self.n_boxes)
        if not 0 <= state.t:
            raise BoxPushError(f"state.t must be >= 0, got {state.t}")
        previous = self.snapshot(e)
        try:
            self._put(e, agents, boxes, delivered, last, int(state.t))
        except BoxPushError:
            self._put(e, previous.agent_pos, previous.box_pos, previous.delivered, previous.last_action, previous.t)
            raise

    def branch(self, state: EnvState, joint_actions: np.ndarray) -> BranchResult:
        """Step B branches of ``state``, branch b under joint_actions[b] (int [B, N]); live copies are untouched."""
        return self._branches.branch(state, joint_actions)

    def counterfactual(self, state: EnvState, joint_action: np.ndarray) -> np.ndarray:
        """float32 [N, 5]: delta_i(u') = ||S_env'(u_i := u') - S_env'(U)||_2, computed locally (0 at u' = u_i)."""
        return self._branches.counterfactual(state, joint_action)

    def counterfactual_pairs(self, state: EnvState, joint_action: np.ndarray, pairs: np.ndarray) -> np.ndarray:
        """float32 [P, 5, 5]: the S_env distance for the joint deviation (u_i', u_j') of each pair (i, j)
        in pairs int [P, 2], computed locally (0 at (u_i, u_j))."""
        return self._branches.counterfactual_pairs(state, joint_action, pairs)

    def counterfactual_sweep(self, state: EnvState, joint_action: np.ndarray, pairs: np.ndarray) -> CounterfactualSweep:
        """The probe's question in one pass: delta [N, 5] and the effect sets (which boxes change) of every
        single deviation, and the effect sets of the joint deviations of pairs int [P, 2]
        (``env_server.branching.CounterfactualSweep``)."""
        return self._branches.sweep(state, joint_action, pairs)


def occupancy_consistent(core: BoxPushCore) -> bool:
    """True when every copy's grids hold exactly its agents and undelivered boxes (a test and debugging aid)."""
    for e in range(core.n_envs):
        expected = grid.Grids(core._empty_grid, 1)
        if grid.write_entities(*expected.args, 0, core._agent_pos[e], core._box_pos[e], core._delivered[e]) >= 0:
            return False
        for mine, live in zip(expected.args, core._grids.args):
            if not np.array_equal(mine[0], live[e]):
                return False
    return True
