"""The run-store interface and its records.

A run store holds, per run: one registry record (config, status, times, host, a few summary figures), the
newest heartbeat of every worker, the newest published policy (versioned bytes) and the run's evaluation
results and progress records. Writers are training drivers; readers are ``sosmarl runs``, the dashboard,
``eval --follow`` and policy servers. Both backends (``LocalRunStore``, ``RedisRunStore``) implement
:class:`RunStore`; ``BufferedRunStore`` wraps either for a training run.
"""

from __future__ import annotations

import enum
import time
from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from typing import Any


class RunStatus(enum.Enum):
    """What a run's driver last said about it. ``LOST`` is never stored: readers derive it from heartbeats."""

    RUNNING = "running"
    FINISHED = "finished"
    """Reached its step or time limit."""
    STOPPED = "stopped"
    """Ended early by Ctrl-C or SIGTERM (with a final checkpoint)."""
    FAILED = "failed"
    """Ended by an error (e.g. the learner died); resumable from its last checkpoint."""
    LOST = "lost"
    """Marked running, but its heartbeats stopped (the driver was killed or its host went away)."""


class StoreUnavailable(RuntimeError):
    """The backend cannot be reached now (the message names it); a training run keeps going without it."""


@dataclass(frozen=True)
class RunRecord:
    """A run's registry entry."""

    run_id: str
    """Unique in one store: the run directory's name."""
    status: RunStatus
    """Stored status (see :meth:`RunStore.effective_status` for the one to show)."""
    started_at: float
    """Unix time the run (or its latest resume) started."""
    host: str
    """Host name of the driver."""
    run_dir: str
    """Path of the run directory on the driver's host."""
    config: dict[str, Any] = field(default_factory=dict)
    """The full run config (plain data)."""
    stopped_at: float | None = None
    """Unix time the run ended; None while it runs."""
    lost_after_seconds: float = 60.0
    """Heartbeat age beyond which a running run is shown as lost."""
    summary: dict[str, Any] = field(default_factory=dict)
    """Latest figures (env_steps, updates, success_rate, eval_success, policy_version, ...), updated as it runs."""

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        data["status"] = self.status.value
        return data

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> RunRecord:
        return cls(**{**data, "status": RunStatus(data["status"])})

    def with_changes(self, status: RunStatus | None = None, stopped_at: float | None = None,
                     summary: dict[str, Any] | None = None) -> RunRecord:
        return RunRecord(**{**self.__dict__, "status": status or self.status,
                            "stopped_at": self.stopped_at if stopped_at is None else stopped_at,
                            "summary": {**self.summary, **(summary or {})}})


@dataclass(frozen=True)
class PublishedPolicy:
    """One published version of a run's policy (safetensors bytes with the run config in their metadata)."""

    version: int
    data: bytes
    published_at: float


class RunStore(ABC):
    """One run store backend. Writes replace or append; a stale policy version never replaces a newer one."""

    description: str = ""
    """Where the store is, for messages (never with a password)."""

    # -- writes (training drivers) --
    @abstractmethod
    def put_run(self, record: RunRecord) -> None: ...

    @abstractmethod
    def update_run(self, run_id: str, status: RunStatus | None = None, stopped_at: float | None = None,
                   summary: dict[str, Any] | None = None) -> None:
        """Change a registered run's status, end time or summary figures (merged into the stored ones)."""

    @abstractmethod
    def heartbeat(self, run_id: str, worker: str, at: float) -> None: ...

    @abstractmethod
    def publish_policy(self, run_id: str, version: int, data: bytes, at: float) -> None:
        """Store ``data`` as the run's newest policy unless a version >= ``version`` is stored; notify followers."""

    @abstractmethod
    def add_eval(self, run_id: str, record: dict[str, Any]) -> None: ...

    @abstractmethod
    def add_progress(self, run_id: str, record: dict[str, Any], keep: int) -> None:
        """Append one progress record and keep the newest ``keep``."""

    # -- reads --
    @abstractmethod
    def runs(self) -> list[RunRecord]:
        """Every registered run, oldest start first."""

    @abstractmethod
    def run(self, run_id: str) -> RunRecord | None: ...

    @abstractmethod
    def heartbeats(self, run_id: str) -> dict[str, float]:
        """Worker name -> Unix time of its newest heartbeat."""

    @abstractmethod
    def policy_version(self, run_id: str) -> int:
        """The newest published version, -1 before any."""

    @abstractmethod
    def latest_policy(self, run_id: str) -> PublishedPolicy | None: ...

    @abstractmethod
    def wait_for_policy(self, run_id: str, after_version: int, timeout: float) -> PublishedPolicy | None:
        """The newest policy once its version exceeds ``after_version``, or None after ``timeout`` seconds."""

    @abstractmethod
    def evals(self, run_id: str) -> list[dict[str, Any]]: ...

    @abstractmethod
    def progress(self, run_id: str) -> list[dict[str, Any]]: ...

    def close(self) -> None:
        """Release connections (a no-op for files)."""

    # -- derived, the same for every backend --
    def effective_status(self, record: RunRecord, now: float | None = None) -> tuple[RunStatus, float | None]:
        """The status to show and the age of the run's newest heartbeat (None without one)."""
        beats = self.heartbeats(record.run_id)
        age = (now or time.time()) - max(beats.values()) if beats else None
        if record.status is RunStatus.RUNNING:
            reference = age if age is not None else (now or time.time()) - record.started_at
            if reference > record.lost_after_seconds:
                return RunStatus.LOST, age
        return record.status, age

    def follow_policy(self, run_id: str, after_version: int = -1, poll_seconds: float = 5.0,
                      until: float | None = None) -> Iterator[PublishedPolicy]:
        """Each newer policy version as it is published (what ``eval --follow`` and policy servers read);
        ends at Unix time ``until`` (None: never)."""
        version = after_version
        while until is None or time.time() < until:
            timeout = poll_seconds if until is None else max(0.0, min(poll_seconds, until - time.time()))
            policy = self.wait_for_policy(run_id, version, timeout)
            if policy is not None and policy.version > version:
                version = policy.version
                yield policy
