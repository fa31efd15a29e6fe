"""Wall time of the parts of one piece of work (the learner's update, a rollout), lap by lap.

The time breakdown of docs/PERFORMANCE.md adds these up per process and phase
(``sosmarl_time_seconds_total{process, phase}``).
"""

from __future__ import annotations

import time
from collections.abc import Callable


class PhaseClock:
    """Seconds spent in each named phase since the clock started: ``lap(name)`` closes the current one."""

    def __init__(self, clock: Callable[[], float] = time.perf_counter) -> None:
        self._clock = clock
        self._start = clock()
        self._last = self._start
        self.phases: dict[str, float] = {}
        """Seconds per phase name (a name lapped twice adds up)."""

    def lap(self, phase: str) -> float:
        """Close the running phase under ``phase``; returns its seconds."""
        now = self._clock()
        seconds = now - self._last
        self.phases[phase] = self.phases.get(phase, 0.0) + seconds
        self._last = now
        return seconds

    def total(self) -> float:
        """Seconds since the clock started."""
        return self._clock() - self._start
