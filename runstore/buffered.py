"""A run store wrapper for training runs: writes never block training, and survive an outage of the store.

Writes go into an ordered outbox that a daemon thread sends to the backend. When the backend is away
(Redis restarted, the connection dropped, a full disk) the thread prints one warning, keeps the writes,
retries with exponential backoff (``store.reconnect_min_seconds`` doubling up to ``reconnect_max_seconds``)
and, once the store answers, sends every held write in order and says so. Repeated writes of the same thing
are merged while they wait (a worker's heartbeat, the newest policy: only the latest matters), so an outage of
any length holds one policy and one heartbeat per worker, plus the run's progress and evaluation records
(bounded by ``store.max_backlog``). Reads go straight to the backend.
"""

from __future__ import annotations

import itertools
import sys
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import Any

from runstore.base import PublishedPolicy, RunRecord, RunStatus, RunStore, StoreUnavailable
from runstore.config import RunStoreConfig

UNAVAILABLE_ERRORS: tuple[type[BaseException], ...] = (StoreUnavailable, OSError)
"""Errors that mean "the store is away, try again later" (anything else is a bug and is not retried)."""


@dataclass
class _Write:
    apply: Callable[[RunStore], None]


@dataclass(frozen=True)
class OutboxStats:
    """What the writer has done so far (for metrics and tests)."""

    sent: int
    pending: int
    dropped: int
    outages: int
    available: bool


class BufferedRunStore(RunStore):
    """``backend`` behind an outbox and a sender thread; ``close`` sends what is left (bounded wait)."""

    def __init__(self, backend: RunStore, config: RunStoreConfig,
                 warn: Callable[[str], None] | None = None) -> None:
        self.backend = backend
        self.config = config
        self.description = backend.description
        self._warn = warn or (lambda text: print(f"warning: {text}", file=sys.stderr, flush=True))
        self._outbox: OrderedDict[Hashable, _Write] = OrderedDict()
        self._unique = itertools.count()
        self._cond = threading.Condition()
        self._closing = False
        self._busy = False
        self._sent = self._dropped = self._outages = 0
        self._available = True
        self._close_deadline = 0.0
        self._thread = threading.Thread(target=self._send_loop, name="run-store-writer", daemon=True)
        self._thread.start()

    # -- the outbox --
    def _enqueue(self, apply: Callable[[RunStore], None], merge_key: Hashable | None = None) -> None:
        with self._cond:
            key = merge_key if merge_key is not None else next(self._unique)
            if key in self._outbox:
                self._outbox[key].apply = apply  # keeps its place in the order, carries the newest value
            else:
                self._outbox[key] = _Write(apply)
                if len(self._outbox) > self.config.max_backlog:
                    self._outbox.popitem(last=False)
                    self._dropped += 1
            self._cond.notify_all()

    def _send_loop(self) -> None:
        delay = self.config.reconnect_min_seconds
        while True:
            with self._cond:
                while not self._outbox and not self._closing:
                    self._cond.wait()
                if not self._outbox:
                    return
                key, write = next(iter(self._outbox.items()))
                self._busy = True
            try:
                write.apply(self.backend)
            except UNAVAILABLE_ERRORS as err:
                with self._cond:
                    self._busy = False
                    if self._available:
                        self._available = False
                        self._outages += 1
                        self._warn(f"{self.description} is unavailable ({err}); training goes on, its writes are "
                                   f"held and sent when it is back (retrying with backoff up to "
                                   f"{self.config.reconnect_max_seconds:g} s)")
                    if self._closing and time.monotonic() >= self._close_deadline:
                        return
                    self._cond.wait(min(delay, max(0.0, self._close_deadline - time.monotonic()))
                                    if self._closing else delay)
                delay = min(2 * delay, self.config.reconnect_max_seconds)
                continue
            with self._cond:
                self._busy = False
                # Only now is it gone from the outbox: a write that failed halfway is sent again (all idempotent).
                if self._outbox.get(key) is write:
                    del self._outbox[key]
                self._sent += 1
                if not self._available:
                    self._available = True
                    self._warn(f"{self.description} is back; sending the {len(self._outbox)} writes still held")
                self._cond.notify_all()
            delay = self.config.reconnect_min_seconds

    def flush(self, timeout: float) -> bool:
        """Wait until every write so far is sent (True) or ``timeout`` passes (False)."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._outbox or self._busy:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(min(left, 0.1))
        return True

    @property
    def stats(self) -> OutboxStats:
        with self._cond:
            return OutboxStats(self._sent, len(self._outbox), self._dropped, self._outages, self._available)

    def close(self) -> None:
        """Send what is held (waiting up to ``store.final_flush_seconds``), then stop; warns about what is left."""
        self.flush(self.config.final_flush_seconds)
        with self._cond:
            self._close_deadline = time.monotonic()
            self._closing = True
            self._cond.notify_all()
        self._thread.join(timeout=max(1.0, self.config.reconnect_max_seconds))
        left = self.stats
        if left.pending or left.dropped:
            self._warn(f"{self.description}: {left.pending} writes could not be sent and {left.dropped} were "
                       "dropped from a full backlog; the run directory holds the same records")
        self.backend.close()

    # -- writes: queued --
    def put_run(self, record: RunRecord) -> None:
        self._enqueue(lambda b: b.put_run(record))

    def update_run(self, run_id: str, status: RunStatus | None = None, stopped_at: float | None = None,
                   summary: dict[str, Any] | None = None) -> None:
        self._enqueue(lambda b: b.update_run(run_id, status, stopped_at, summary))

    def heartbeat(self, run_id: str, worker: str, at: float) -> None:
        self._enqueue(lambda b: b.heartbeat(run_id, worker, at), (RunStore.heartbeat, run_id, worker))

    def publish_policy(self, run_id: str, version: int, data: bytes, at: float) -> None:
        self._enqueue(lambda b: b.publish_policy(run_id, version, data, at), (RunStore.publish_policy, run_id))

    def add_eval(self, run_id: str, record: dict[str, Any]) -> None:
        self._enqueue(lambda b: b.add_eval(run_id, record))

    def add_progress(self, run_id: str, record: dict[str, Any], keep: int) -> None:
        self._enqueue(lambda b: b.add_progress(run_id, record, keep))

    # -- reads: straight through --
    def runs(self) -> list[RunRecord]:
        return self.backend.runs()

    def run(self, run_id: str) -> RunRecord | None:
        return self.backend.run(run_id)

    def heartbeats(self, run_id: str) -> dict[str, float]:
        return self.backend.heartbeats(run_id)

    def policy_version(self, run_id: str) -> int:
        return self.backend.policy_version(run_id)

    def latest_policy(self, run_id: str) -> PublishedPolicy | None:
        return self.backend.latest_policy(run_id)

    def wait_for_policy(self, run_id: str, after_version: int, timeout: float) -> PublishedPolicy | None:
        return self.backend.wait_for_policy(run_id, after_version, timeout)

    def evals(self, run_id: str) -> list[dict[str, Any]]:
        return self.backend.evals(run_id)

    def progress(self, run_id: str) -> list[dict[str, Any]]:
        return self.backend.progress(run_id)
