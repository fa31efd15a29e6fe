"""The ``store`` section of a run config: how often a run writes to its run store and how it rides out outages.

The store's address is deliberately *not* a config key: a Redis URL may carry a password, and the run config
is written to ``RUN_DIR/config.yaml``. It comes from ``--run-store URL`` or ``SOSMARL_RUN_STORE`` instead.
"""

from __future__ import annotations

from pydantic import Field, model_validator

from common.config_io import require
from common.config_model import ConfigModel


class RunStoreConfig(ConfigModel):
    """Write rates and outage handling of a run's run-store records (docs/OPERATIONS.md)."""

    SECTION = "store"

    heartbeat_seconds: float = Field(5.0, gt=0)
    """Seconds between two stored heartbeats of one worker (the driver relays each actor's as its results arrive)."""
    lost_after_seconds: float = Field(60.0, gt=0)
    """A run still marked running whose newest heartbeat is older than this is shown as lost."""
    publish_every: int = Field(10, ge=1)
    """Learner updates between two policy publishes to the store (the final policy is always published)."""
    progress_points: int = Field(5000, ge=1)
    """Progress records (one per update) kept per run in the store; older ones are trimmed (metrics.jsonl keeps all)."""
    reconnect_min_seconds: float = Field(0.5, gt=0)
    """First wait before retrying a store that went away; doubled after each failure."""
    reconnect_max_seconds: float = Field(30.0, gt=0)
    """Longest wait between two retries."""
    max_backlog: int = Field(100_000, ge=1)
    """Writes held while the store is away; beyond it the oldest are dropped (with a warning that counts them)."""
    final_flush_seconds: float = Field(10.0, ge=0)
    """At the end of a run, how long to wait for held writes to reach a store that is still away."""

    @model_validator(mode="after")
    def _waits_agree(self) -> RunStoreConfig:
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
        return self
