"""What the rollout workers send and the learner consumes: a time-major trajectory batch.

The learner defines the format it consumes (data flows actors -> learner).
Every array is numpy, time-major: T transitions of E environment copies of N
agents (M boxes); observation-side arrays have T + 1 rows, the last being the
state after the final transition (for bootstrapping). The groups recorded at
each row are the ones the policy acted with, so the learner replays exactly
the decision order the behaviour policy used.

A copy whose episode hits the step limit is reset by its worker, so the row
after a truncated transition is the next episode's start; the state the
truncated episode ended in travels beside the rows in :class:`FinalStates`,
and the learner bootstraps a truncated transition from it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class EpisodeStats:
    """Outcomes of the episodes that finished inside one batch (K episodes)."""

    returns: np.ndarray
    """float32 [K]: undiscounted team return."""
    success: np.ndarray
    """bool [K]: every box delivered."""
    reach_rate: np.ndarray
    """float32 [K]: fraction of boxes delivered."""
    length: np.ndarray
    """int32 [K]: steps taken."""

    @staticmethod
    def empty() -> EpisodeStats:
        return EpisodeStats(np.zeros(0, np.float32), np.zeros(0, bool), np.zeros(0, np.float32), np.zeros(0, np.int32))

    @staticmethod
    def concat(parts: list[EpisodeStats]) -> EpisodeStats:
        if not parts:
            return EpisodeStats.empty()
        return EpisodeStats(
            np.concatenate([p.returns for p in parts]),
            np.concatenate([p.success for p in parts]),
            np.concatenate([p.reach_rate for p in parts]),
            np.concatenate([p.length for p in parts]),
        )

    @property
    def count(self) -> int:
        return int(self.returns.shape[0])


STATE_FIELDS = ("grid", "box_mask", "agent_pos", "last_action", "box_pos", "delivered", "potential", "group_id", "order",
                "recurrent")
"""The per-row fields of a state (observation, global state and the groups the policy formed there)."""


@dataclass(frozen=True)
class FinalStates:
    """The F states that truncated episodes of a batch ended in (what the row after a truncation is not).

    Each field has the layout of the batch's field of the same name without its [T+1, E] prefix: one
    row per truncated transition (t, e), in (t, e) order. The groups are those the behaviour policy
    forms in that state, which the learner's target pass decodes with.
    """

    step: np.ndarray
    """int64 [F]: t of the truncated transition."""
    env: np.ndarray
    """int64 [F]: its copy e."""
    grid: np.ndarray
    """uint8 [F, N, C, 11, 11]."""
    box_mask: np.ndarray
    """bool [F, N, x]."""
    agent_pos: np.ndarray
    """int16 [F, N, 2]."""
    last_action: np.ndarray
    """int8 [F, N]."""
    box_pos: np.ndarray
    """int16 [F, M, 2]."""
    delivered: np.ndarray
    """bool [F, M]."""
    potential: np.ndarray
    """int32 [F, M]."""
    group_id: np.ndarray
    """int64 [F, N]."""
    order: np.ndarray
    """int64 [F, N]."""
    recurrent: np.ndarray
    """float32 [F, N, Dr]."""

    @staticmethod
    def concat(parts: list[FinalStates], like: dict[str, np.ndarray]) -> FinalStates:
        """The parts in order; ``like`` (one batch row of each state field, [E, ...]) shapes an empty result."""
        fields = {name: np.concatenate([getattr(p, name) for p in parts]) if parts else like[name][:0]
                  for name in STATE_FIELDS}
        step = np.concatenate([p.step for p in parts]) if parts else np.zeros(0, np.int64)
        env = np.concatenate([p.env for p in parts]) if parts else np.zeros(0, np.int64)
        return FinalStates(step=step.astype(np.int64), env=env.astype(np.int64), **fields)

    @property
    def count(self) -> int:
        return int(self.step.shape[0])

    def nbytes(self) -> int:
        return sum(getattr(self, name).nbytes for name in ("step", "env", *STATE_FIELDS))


@dataclass(frozen=True)
class TrajectoryBatch:
    """T steps of E copies, as sampled by one rollout worker with one policy version."""

    grid: np.ndarray
    """uint8 [T+1, E, N, C, 11, 11]: observations."""
    box_mask: np.ndarray
    """bool [T+1, E, N, x]: which box slots of each observation hold a box."""
    agent_pos: np.ndarray
    """int16 [T+1, E, N, 2]: S_agent positions."""
    last_action: np.ndarray
    """int8 [T+1, E, N]: S_agent last actions."""
    box_pos: np.ndarray
    """int16 [T+1, E, M, 2]: S_env box anchors."""
    delivered: np.ndarray
    """bool [T+1, E, M]: S_env delivered flags."""
    potential: np.ndarray
    """int32 [T+1, E, M]: S_env box potentials."""
    group_id: np.ndarray
    """int64 [T+1, E, N]: group of each agent at each row (the groups the policy acted with)."""
    order: np.ndarray
    """int64 [T+1, E, N]: decision position of each agent in its group."""
    recurrent: np.ndarray
    """float32 [T+1, E, N, Dr]: the recurrent state h_{t-1} each agent acted with at each row
    (``ModelConfig.recurrent``; Dr = 0 without it): the learner's passes start from it."""
    actions: np.ndarray
    """int64 [T, E, N]: joint actions taken."""
    log_prob: np.ndarray
    """float32 [T, E, N]: behaviour log pi(a_m | o_g, a_{1:m-1})."""
    reward: np.ndarray
    """float32 [T, E]: team reward."""
    terminated: np.ndarray
    """bool [T, E]: every box delivered at this transition."""
    truncated: np.ndarray
    """bool [T, E]: step limit reached at this transition (the next row starts a new episode)."""
    policy_version: int
    """Version of the weights that sampled the whole batch."""
    worker_id: int
    """Which rollout worker produced it."""
    height: int
    """Map height H (normalises positions)."""
    width: int
    """Map width W."""
    episodes: EpisodeStats
    """Episodes that finished inside this batch."""
    final: FinalStates
    """The states the truncated transitions (``truncated``) led to, before their copies were reset."""
    scenario_starts: bool = True
    """Every episode of the batch started from the scenario's own start distribution: False while the
    worker's start curriculum (``actors.curriculum``) still places boxes and agents itself."""

    @property
    def steps(self) -> int:
        """T: transitions per copy."""
        return int(self.actions.shape[0])

    @property
    def n_envs(self) -> int:
        return int(self.actions.shape[1])

    @property
    def n_agents(self) -> int:
        return int(self.actions.shape[2])

    @property
    def env_steps(self) -> int:
        """T * E environment steps."""
        return self.steps * self.n_envs

    @property
    def agent_steps(self) -> int:
        """T * E * N agent-steps."""
        return self.env_steps * self.n_agents

    def nbytes(self) -> int:
        """Size of the arrays (what crosses the object store)."""
        return sum(getattr(self, name).nbytes for name in _ARRAY_FIELDS) + self.final.nbytes()

    def next_rows(self) -> np.ndarray:
        """int64 [T * E]: the state row each transition row r = t * E + e leads to: r + E, or for a truncated
        transition the final state's row (T + 1) * E + j (the final states follow the batch's rows)."""
        steps, n_envs = self.steps, self.n_envs
        nxt = np.arange(steps * n_envs, dtype=np.int64) + n_envs
        nxt[self.final.step * n_envs + self.final.env] = (steps + 1) * n_envs + np.arange(self.final.count)
        return nxt


_ARRAY_FIELDS = (
    "grid", "box_mask", "agent_pos", "last_action", "box_pos", "delivered", "potential",
    "group_id", "order", "recurrent", "actions", "log_prob", "reward", "terminated", "truncated",
)
