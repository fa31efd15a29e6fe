"""Prioritised start anchors: the curriculum places boxes where the team fails most (training harness only).

A reverse curriculum that draws its box anchors uniformly and promotes on the success of all its episodes
can leave a kind of start behind for good: on ``close-1b2a-10`` one push direction is a third of the
level-0 starts, a team that masters the other two succeeds on about 67% of them, above the 60% that
promotes, and from then on those starts are rare, the entropy falls, and the final greedy policy fails on
every box that starts in that column (``benchmarks/failure_map.py``; docs/LEARNING.md). In the spirit of
Prioritized Level Replay (Jiang et al. 2021) and of Florensa et al.'s "starts of intermediate difficulty",
each box's start anchor is drawn with weight

    w(a) = floor + (1 - s(a)),

where s(a) is an exponential moving average (rate ``rate``) of whether the boxes that started at anchor a
were delivered, from every training episode (the scenario's own starts too), and 1/2 before any, for a
share ``explore.priority_fraction`` of the curriculum's starts; the others are drawn uniformly and alone
decide the promotions. A failed kind of start then holds much of the curriculum's starts at every level,
while the radius grows with the typical start: a start that fails because it needs a later level's skill
(a push that changes direction needs the walk around the box that larger radii teach) does not hold the
curriculum back. (Measured: with every start prioritised and counted, one seed of three stayed at radius 2
for 300 of 500 updates, on exactly those starts.)
"""

from __future__ import annotations

import numpy as np

__all__ = ["StartPriorities"]

PRIOR_SUCCESS = 0.5
"""s(a) of an anchor no box has started from yet."""


class StartPriorities:
    """Per-anchor delivery estimates s [H, W] of the boxes' start anchors, and the weights drawn from them."""

    def __init__(self, height: int, width: int, rate: float, floor: float) -> None:
        if not 0 < rate <= 1:
            raise ValueError(f"rate must lie in (0, 1], got {rate}")
        if floor <= 0:
            raise ValueError(f"floor must be > 0, got {floor}")
        self.rate = rate
        self.floor = floor
        self.success = np.full((height, width), PRIOR_SUCCESS)  # float64 [H, W]: s(a)

    def record(self, anchors: np.ndarray, delivered: np.ndarray) -> None:
        """Outcomes of boxes: anchors int [K, 2] where each started, delivered bool [K] by its episode's end.

        The updates run in order, so an anchor listed twice moves twice (as two episodes would)."""
        anchors = np.asarray(anchors).reshape(-1, 2)
        outcome = np.asarray(delivered, dtype=np.float64).reshape(-1)
        if len(anchors) != len(outcome):
            raise ValueError(f"{len(anchors)} anchors but {len(outcome)} outcomes")
        for (r, c), x in zip(anchors, outcome, strict=True):
            self.success[r, c] += self.rate * (x - self.success[r, c])

    def weights(self) -> np.ndarray:
        """float64 [H, W]: the unnormalised draw weight floor + (1 - s(a)) of every anchor."""
        return self.floor + (1.0 - self.success)
