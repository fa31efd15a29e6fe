"""A bounded replay of recent trajectory batches for extra critic steps (sample reuse on the critic side).

In close cooperation the rewarded joint pushes are rare (a few per 1024-step batch under random play),
and an on-policy critic that sees each batch once does not rank the joint push first before the actor
commits (docs/LEARNING.md). The learner keeps the last ``capacity`` batches and, after each update, takes
extra critic-only steps on state rows drawn from them, a fraction of the rows from the *rewarded* ones
(team reward above ``REWARDED``: the pushes that moved a box). The targets are one-step greedy targets
r + gamma Q_tot'(s', greedy joint action) of the current target networks, which are valid for
transitions of any behaviour policy (Q-learning), unlike the TD(lambda) returns of the on-policy pass.

Memory is bounded by ``capacity`` batches (each about 2.2 MB for 2 agents x 1024 env steps, and as much again
for its prepared rows: the learner stores each batch with its :class:`learner.rows.StateRows`, so that a
replayed row is never prepared twice).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
import torch

from learner.batch import TrajectoryBatch
from learner.rows import StateRows

REWARDED = 0.5
"""Team reward above which a transition counts as rewarded (a push that moved a box: +1, a delivery +11;
the shaping terms and the -0.5 lone-push penalty stay below)."""
PENALISED = -0.25
"""Team reward below which a transition counts as penalised: a lone push (-0.5, with shaping of at most
about +-0.21 a step); a step without a push stays above it."""


@dataclass(frozen=True)
class ReplaySample:
    """State rows of one stored batch to take a critic step on."""

    batch: TrajectoryBatch
    """The stored batch."""
    rows: np.ndarray
    """int64 [R] sorted distinct state rows r = t * E + e of that batch (t < T)."""
    data: StateRows | None = None
    """The batch's prepared rows, when it was stored with them."""


@dataclass(frozen=True)
class ReplayRows:
    """A replay sample ready for a critic step: the rows with their rewards, ends and actions as tensors."""

    data: StateRows
    """The stored batch's prepared rows."""
    rows: np.ndarray
    """int64 [R]: the sampled state rows."""
    next_rows: np.ndarray
    """int64 [R]: the state row each row's transition led to (``TrajectoryBatch.next_rows``: r + E, or the
    final state of a truncated episode)."""
    reward: torch.Tensor
    """float [R]: team reward of each row's transition."""
    terminated: torch.Tensor
    """bool [R]."""
    actions: torch.Tensor
    """int64 [R * N]: the joint actions of the rows, flat agent layout."""

    @staticmethod
    def of(sample: ReplaySample) -> ReplayRows:
        batch, rows = sample.batch, sample.rows
        if sample.data is None:
            raise ValueError("the replay holds this batch without its prepared rows (CriticReplay.add(batch, data))")
        data = sample.data
        agents = data.agent_ids(rows)
        return ReplayRows(
            data=data, rows=rows, next_rows=batch.next_rows()[rows],
            reward=data.tensor(batch.reward.reshape(-1)[rows]), terminated=data.tensor(batch.terminated.reshape(-1)[rows]),
            actions=data.tensor(batch.actions.reshape(-1)[agents].astype(np.int64)),
        )


class CriticReplay:
    """The last ``capacity`` batches and, for each, its rewarded rows."""

    def __init__(self, capacity: int, seed: int = 0) -> None:
        if capacity < 1:
            raise ValueError(f"replay capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        # (batch, rewarded rows, penalised rows, prepared rows) per stored batch
        self._batches: deque[tuple[TrajectoryBatch, np.ndarray, np.ndarray, StateRows | None]] = deque(maxlen=capacity)
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return len(self._batches)

    def add(self, batch: TrajectoryBatch, data: StateRows | None = None) -> None:
        """Store ``batch`` with its prepared rows (the oldest one goes when the replay is full)."""
        reward = batch.reward.reshape(-1)
        rewarded, penalised = np.flatnonzero(reward > REWARDED), np.flatnonzero(reward < PENALISED)  # rows t * E + e
        self._batches.append((batch, rewarded, penalised, data))

    @property
    def rewarded_rows(self) -> int:
        """Rewarded rows held in all stored batches."""
        return sum(len(r) for _, r, _, _ in self._batches)

    @property
    def penalised_rows(self) -> int:
        """Penalised rows (lone pushes) held in all stored batches."""
        return sum(len(p) for _, _, p, _ in self._batches)

    def sample(self, n_rows: int, rewarded_fraction: float, penalised_fraction: float = 0.0) -> ReplaySample:
        """Up to ``n_rows`` distinct rows of one stored batch chosen uniformly; about ``rewarded_fraction`` of
        them from its rewarded rows and ``penalised_fraction`` from its penalised ones (each drawn with
        replacement, so repeats merge; a batch without such rows gives uniform rows instead), the rest uniform."""
        if not self._batches:
            raise ValueError("the replay is empty")
        batch, rewarded, penalised, data = self._batches[int(self.rng.integers(len(self._batches)))]
        total = batch.steps * batch.n_envs
        picked = []
        for special, fraction in ((rewarded, rewarded_fraction), (penalised, penalised_fraction)):
            count = int(round(n_rows * fraction)) if len(special) else 0
            if count:
                picked.append(self.rng.choice(special, size=count))
        n_uniform = n_rows - sum(len(p) for p in picked)
        picked.append(self.rng.choice(total, size=min(max(n_uniform, 0), total), replace=False))
        return ReplaySample(batch, np.unique(np.concatenate(picked)).astype(np.int64), data)
