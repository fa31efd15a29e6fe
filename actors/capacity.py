"""Rollout workers that return nothing: say so, and end a run that has waited too long for capacity.

On a cluster a replaced rollout worker (its node was lost) or one that ``rollout.num_workers`` asks for
beyond what the nodes hold waits in Ray's queue until a node with free resources joins; Ray says nothing
about it, and a run whose every worker waits would train no more without a word. The watch times each
worker's batch in flight: past ``notice_seconds`` it writes one line naming the worker and what it waits
for; when no batch has come back for ``cluster.capacity_wait_seconds`` and the learner has nothing left to
learn from, the run ends as a stopped run does, with a final checkpoint (docs/OPERATIONS.md, "Several nodes").
"""

from __future__ import annotations

import sys
from collections.abc import Callable

CAPACITY_NOTICE_SECONDS = 60.0
"""A rollout worker whose batch has been in flight this long is named on stderr (once per batch): a batch of
the recipes takes seconds, a fresh actor's first one under a minute on a busy 2-core machine."""


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


class CapacityWatch:
    """The launch time of each rollout worker's batch in flight, and the time of the last batch back."""

    def __init__(self, wait_seconds: float, clock: Callable[[], float], waits_for: str,
                 warn: Callable[[str], None] = _stderr, notice_seconds: float = CAPACITY_NOTICE_SECONDS) -> None:
        self.wait_seconds, self.clock, self.waits_for, self.warn = wait_seconds, clock, waits_for, warn
        self.notice_seconds = min(notice_seconds, wait_seconds)
        self.in_flight: dict[int, float] = {}  # worker id -> when its batch was asked for
        self.noticed: set[int] = set()
        self.last_batch = clock()
        self.exhausted = False

    def launched(self, worker_id: int) -> None:
        self.in_flight[worker_id] = self.clock()
        self.noticed.discard(worker_id)

    def returned(self, worker_id: int) -> None:
        self.in_flight.pop(worker_id, None)
        self.last_batch = self.clock()

    def check(self, learner_idle: bool) -> bool:
        """Name the workers that wait; True (for good) once the run has waited ``wait_seconds`` with the
        learner idle (no batch queued, no update in flight) and no batch back."""
        now = self.clock()
        for worker_id, since in self.in_flight.items():
            if worker_id not in self.noticed and now - since >= self.notice_seconds:
                self.noticed.add(worker_id)
                self.warn(f"warning: rollout worker {worker_id} has returned no batch for {now - since:.0f} s; "
                          f"it may be waiting for a node with {self.waits_for} (the run waits up to "
                          f"cluster.capacity_wait_seconds={self.wait_seconds:g} s for one)")
        if learner_idle and self.in_flight and now - self.last_batch >= self.wait_seconds:
            if not self.exhausted:
                self.warn(f"error: no rollout worker returned a batch for {now - self.last_batch:.0f} s: no node "
                          f"with {self.waits_for} is left; the run ends with a final checkpoint")
            self.exhausted = True
        return self.exhausted
