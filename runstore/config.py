"""The ``store`` section of a run config: how often a run writes to its run store and how it rides out outages.

The store's address is deliberately *not* a config key: a Redis URL may carry a password, and the run config
is written to ``RUN_DIR/config.yaml``. It comes from ``--run-store URL`` or ``SOSMARL_RUN_STORE`` instead.
"""

from __future__ import annotations

from dataclasses import dataclass

from common.config_io import require


@dataclass(frozen=True)
class RunStoreConfig:
    """Write rates and outage handling of a run's run-store records (docs/OPERATIONS.md)."""

    heartbeat_seconds: float = 5.0
    """Seconds between two stored heartbeats of one worker (the driver relays each actor's as its results arrive)."""
    lost_after_seconds: float = 60.0
    """A run still marked running whose newest heartbeat is older than this is shown as lost."""
    publish_every: int = 10
    """Learner updates between two policy publishes to the store (the final policy is always published)."""
    progress_points: int = 5000
    """Progress records (one per update) kept per run in the store; older ones are trimmed (metrics.jsonl keeps all)."""
    reconnect_min_seconds: float = 0.5
    """First wait before retrying a store that went away; doubled after each failure."""
    reconnect_max_seconds: float = 30.0
    """Longest wait between two retries."""
    max_backlog: int = 100_000
    """Writes held while the store is away; beyond it the oldest are dropped (with a warning that counts them)."""
    final_flush_seconds: float = 10.0
    """At the end of a run, how long to wait for held writes to reach a store that is still away."""

    def __post_init__(self) -> None:
        # A float bound reads ``not a < b``, not ``a >= b``: the same verdict as ever for NaN.
        for name in ("heartbeat_seconds", "lost_after_seconds", "reconnect_min_seconds", "reconnect_max_seconds"):
            require(not getattr(self, name) <= 0, f"store.{name} must be > 0, got {getattr(self, name)}")
        require(
            not self.reconnect_max_seconds < self.reconnect_min_seconds,
            f"store.reconnect_max_seconds ({self.reconnect_max_seconds}) must be >= "
            f"store.reconnect_min_seconds ({self.reconnect_min_seconds})",
        )
        require(
            not self.lost_after_seconds <= self.heartbeat_seconds,
            f"store.lost_after_seconds ({self.lost_after_seconds}) must exceed store.heartbeat_seconds "
            f"({self.heartbeat_seconds}): a healthy run would show as lost",
        )
        for name in ("publish_every", "progress_points", "max_backlog"):
            require(getattr(self, name) >= 1, f"store.{name} must be >= 1, got {getattr(self, name)}")
        require(
            not self.final_flush_seconds < 0, f"store.final_flush_seconds must be >= 0, got {self.final_flush_seconds}"
        )
