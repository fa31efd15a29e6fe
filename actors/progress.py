"""What a user watches during a run: the progress record (progress line, ``metrics.jsonl``) and its rates."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from actors.evaluation import EvalResult
from actors.messages import RunCounters
from learner.batch import EpisodeStats


@dataclass
class Progress:
    """What a user watches during a run (the progress line and ``metrics.jsonl``)."""

    env_steps: int = 0
    agent_steps: int = 0
    updates: int = 0
    episodes: int = 0
    wall_seconds: float = 0.0
    steps_per_second: float = 0.0
    success_rate: float = 0.0
    reach_rate: float = 0.0
    mean_return: float = 0.0
    policy_version: int = 0
    worker_version: int = -1
    policy_lag: float = 0.0
    dropped_batches: int = 0
    worker_restarts: int = 0
    learner_restarts: int = 0
    store_restarts: int = 0
    probe_labels: int = 0
    probe_label_lag: float = 0.0
    probe_restarts: int = 0
    label_replay: int = 0
    curriculum_radius: int = -1
    """The start-curriculum radius of the rollout worker farthest behind (-1: every worker's starts are the
    scenario's own)."""
    losses: dict[str, float] = field(default_factory=dict)
    time_breakdown: dict[str, dict[str, float]] = field(default_factory=dict)
    """Wall seconds per process (``learner``, ``rollout`` summed over its workers) and phase since the run
    (this sitting) started: the time breakdown of docs/PERFORMANCE.md."""
    last_eval: EvalResult | None = None

    def as_dict(self) -> dict[str, Any]:
        data = {k: v for k, v in self.__dict__.items() if k != "last_eval"}
        data["eval"] = None if self.last_eval is None else self.last_eval.summary()
        return data

    def add_phases(self, process: str, phases: dict[str, float]) -> None:
        """Add one piece of work's seconds by phase to ``time_breakdown[process]``."""
        row = self.time_breakdown.setdefault(process, {})
        for phase, seconds in phases.items():
            row[phase] = row.get(phase, 0.0) + seconds

    def set_counters(self, counters: RunCounters) -> None:
        """Take the totals of a checkpoint (on resume, and after a learner restart)."""
        self.env_steps, self.agent_steps = counters.env_steps, counters.agent_steps
        self.updates, self.episodes = counters.updates, counters.episodes

    def counters(self, wall_seconds: float) -> RunCounters:
        return RunCounters(self.env_steps, self.agent_steps, self.updates, self.episodes, wall_seconds)


class RecentEpisodes:
    """Success / reach / return over the last ``size`` finished episodes."""

    def __init__(self, size: int = 100) -> None:
        self.success: deque[float] = deque(maxlen=size)
        self.reach: deque[float] = deque(maxlen=size)
        self.returns: deque[float] = deque(maxlen=size)

    def add(self, stats: EpisodeStats) -> None:
        self.success.extend(stats.success.astype(float).tolist())
        self.reach.extend(stats.reach_rate.tolist())
        self.returns.extend(stats.returns.tolist())

    def means(self) -> tuple[float, float, float]:
        if not self.success:
            return 0.0, 0.0, 0.0
        return float(np.mean(self.success)), float(np.mean(self.reach)), float(np.mean(self.returns))


class StepRate:
    """Env steps per second over a window that restarts every ``window`` seconds."""

    def __init__(self, now: float, window: float = 10.0) -> None:
        self.start, self.steps, self.window = now, 0, window

    def add(self, steps: int) -> None:
        self.steps += steps

    def rate(self, now: float) -> float:
        return self.steps / max(now - self.start, 1e-9)

    def roll(self, now: float) -> None:
        """Start a new window once the current one is older than ``window`` (called after each report)."""
        if now - self.start > self.window:
            self.start, self.steps = now, 0
