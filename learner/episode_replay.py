"""The off-policy learner's bounded replay: the trajectory segments it received, sampled as transitions.

Rollout workers send fixed-length segments (T steps of E copies, across episode boundaries, marked by
``terminated`` / ``truncated``) rather than whole episodes. The QMIX agent network here is feed-forward
(CNN + GAT, no recurrent state), so a transition (s_t, a_t, r_t, s_{t+1}) is all a TD target needs and
sampling transitions from stored segments is equivalent to pymarl's sampling of whole episodes followed by
an unroll; the episode structure survives in the flags. Memory is bounded by ``capacity`` transitions
(env steps): adding a segment evicts the oldest ones until the total fits.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from learner.batch import TrajectoryBatch
from learner.config import ConfigError


@dataclass(frozen=True)
class SegmentSample:
    """Transitions drawn from one stored segment."""

    batch: TrajectoryBatch
    """The stored segment."""
    rows: np.ndarray
    """int64 [R] sorted distinct transition rows r = t * E + e of that segment (t < T)."""


class EpisodeReplay:
    """The newest segments holding at most ``capacity`` transitions in all."""

    def __init__(self, capacity: int, seed: int = 0) -> None:
        if capacity < 1:
            raise ConfigError(f"replay capacity must be >= 1 transition, got {capacity}")
        self.capacity = capacity
        self._segments: deque[TrajectoryBatch] = deque()
        self._transitions = 0
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        """Stored segments."""
        return len(self._segments)

    @property
    def transitions(self) -> int:
        """Stored transitions (env steps), never above ``capacity``."""
        return self._transitions

    def nbytes(self) -> int:
        """Bytes of the stored arrays."""
        return sum(b.nbytes() for b in self._segments)

    def add(self, batch: TrajectoryBatch) -> None:
        """Store ``batch``; the oldest segments go until the total fits ``capacity``."""
        if batch.env_steps > self.capacity:
            raise ConfigError(
                f"a trajectory batch of {batch.env_steps} env steps does not fit a replay of {self.capacity} "
                "transitions: raise baselines.qmix.replay_transitions or shrink rollout.envs_per_worker x length"
            )
        self._segments.append(batch)
        self._transitions += batch.env_steps
        while self._transitions > self.capacity:
            self._transitions -= self._segments.popleft().env_steps

    def sample(self, n_rows: int, n_segments: int) -> list[SegmentSample]:
        """About ``n_rows`` distinct transitions: ``n_segments`` distinct segments drawn uniformly (fewer when
        fewer are stored), the rows split evenly between them and drawn uniformly without replacement."""
        if not self._segments:
            raise ValueError("the replay is empty")
        if n_rows < 1 or n_segments < 1:
            raise ValueError(f"n_rows and n_segments must be >= 1, got {n_rows} and {n_segments}")
        k = min(n_segments, len(self._segments))
        picked = np.sort(self.rng.choice(len(self._segments), size=k, replace=False))
        shares = np.full(k, n_rows // k) + (np.arange(k) < n_rows % k)
        out = []
        for idx, share in zip(picked, shares, strict=True):
            batch = self._segments[int(idx)]
            size = min(int(share), batch.env_steps)
            if size:
                rows = np.sort(self.rng.choice(batch.env_steps, size=size, replace=False)).astype(np.int64)
                out.append(SegmentSample(batch, rows))
        return out
