"""The typed messages between the actors and the driver (small: trajectory data travels by reference).

Each is a frozen dataclass holding only what its reader uses; Ray pickles them like any value.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field

from actors.probe_types import ProbeRequest
from learner.batch import EpisodeStats


@dataclass(frozen=True)
class RolloutInfo:
    """What a rollout actor sends the driver with each batch (the batch itself goes to the learner by reference)."""

    worker_id: int
    """The rollout worker's slot."""
    version: int
    """Policy version the batch was sampled with."""
    env_steps: int
    """Environment steps (all copies) in the batch."""
    episodes: EpisodeStats
    """Outcomes of the episodes that finished in the batch."""
    probe_requests: tuple[ProbeRequest, ...] = ()
    """Counterfactual-probe requests sampled from the batch (for the probe pool)."""
    pull_seconds: float = 0.0
    """The actor's time to check for and fetch new weights before the batch."""
    rollout_seconds: float = 0.0
    """The actor's time to sample the batch."""
    phases: dict[str, float] = field(default_factory=dict)
    """Wall seconds of the actor since its previous batch, by phase (``idle``, ``weights``, ``env``,
    ``inference``, ``probes``): the rollout's row of the time breakdown (docs/PERFORMANCE.md)."""
    curriculum_radius: int = -1
    """The worker's start-curriculum radius after the batch (-1: its starts are the scenario's own)."""


@dataclass(frozen=True)
class UpdateReport:
    """What the learner actor returns from one update (the new weights go to the weight store by reference)."""

    version: int
    """Policy version after the update."""
    lag: int
    """Policy lag of the batch."""
    dropped: bool
    """The batch was too stale and was not learned from."""
    seconds: float
    """Wall time of the update (scoring steps included)."""
    env_steps: int
    """Environment steps in the batch."""
    agent_steps: int
    """Agent-steps in the batch."""
    losses: dict[str, float] = field(default_factory=dict)
    """Mean of each loss (the scoring nets' too) over the update."""
    label_replay: int = 0
    """Agent samples in the scoring replay."""
    phases: dict[str, float] = field(default_factory=dict)
    """Wall seconds of the learner process since its previous update, by phase (``idle``, the update's own
    phases, ``scoring``, ``weights``): the learner's row of the time breakdown (docs/PERFORMANCE.md)."""


@dataclass(frozen=True)
class RunCounters:
    """The run's totals, saved in every checkpoint and restored on resume or after a learner restart."""

    env_steps: int = 0
    """Environment steps (all copies) the learner consumed."""
    agent_steps: int = 0
    """Agent-steps the learner consumed."""
    updates: int = 0
    """Learner updates done."""
    episodes: int = 0
    """Episodes finished in rollout workers."""
    wall_seconds: float = 0.0
    """Training wall time of the run so far (over all resumes)."""

    @classmethod
    def from_dict(cls, data: Mapping[str, float]) -> RunCounters:
        """From a checkpoint's ``counters`` (missing keys are 0: checkpoints of older versions)."""
        return cls(int(data.get("env_steps", 0)), int(data.get("agent_steps", 0)), int(data.get("updates", 0)),
                   int(data.get("episodes", 0)), float(data.get("wall_seconds", 0.0)))

    def as_dict(self) -> dict[str, float]:
        """The checkpoint's ``counters`` (plain numbers: checkpoints load with ``weights_only``)."""
        return asdict(self)
