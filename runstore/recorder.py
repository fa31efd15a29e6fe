"""What a training driver tells its run store, and when: the hooks ``actors.wiring.run_training`` calls.

The driver relays every worker's heartbeat: it beats for a rollout worker, the learner or the probe pool
each time a result arrives from it, and for itself on every turn of its loop, each at most once per
``store.heartbeat_seconds``. Actors therefore need no connection to the store (a cluster node may not reach
it), and a run whose driver died stops beating as a whole and shows as lost.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from typing import Any

from runstore.base import RunRecord, RunStatus, RunStore
from runstore.buffered import BufferedRunStore, OutboxStats
from runstore.config import RunStoreConfig

SUMMARY_KEYS = ("env_steps", "agent_steps", "updates", "episodes", "wall_seconds", "steps_per_second",
                "success_rate", "reach_rate", "mean_return", "policy_version", "policy_lag")
"""Progress figures copied into the registry record's summary (what ``sosmarl runs`` lists)."""


class RunRecorder:
    """Writes one run's registry record, heartbeats, policies, evaluations and progress to ``store``."""

    def __init__(self, store: RunStore, run_id: str, config: RunStoreConfig,
                 clock: Callable[[], float] = time.time) -> None:
        self.store = store
        self.run_id = run_id
        self.config = config
        self.clock = clock
        self._last_beat: dict[str, float] = {}
        self._published = -1

    def started(self, run_config: dict[str, Any], run_dir: str) -> None:
        now = self.clock()
        self.store.put_run(RunRecord(
            run_id=self.run_id, status=RunStatus.RUNNING, started_at=now, host=socket.gethostname(),
            run_dir=run_dir, config=run_config, lost_after_seconds=self.config.lost_after_seconds,
        ))
        self.beat("driver", force=True)

    def beat(self, worker: str, force: bool = False) -> None:
        now = self.clock()
        if force or now - self._last_beat.get(worker, -1e18) >= self.config.heartbeat_seconds:
            self._last_beat[worker] = now
            self.store.heartbeat(self.run_id, worker, now)

    def progress(self, record: dict[str, Any]) -> None:
        self.store.add_progress(self.run_id, {**record, "time": self.clock()}, self.config.progress_points)
        self.store.update_run(self.run_id, summary={k: record[k] for k in SUMMARY_KEYS if k in record})
        self.beat("driver")

    def policy_due(self, version: int) -> bool:
        """A policy of ``version`` should be published now (every ``store.publish_every`` versions)."""
        return version >= self._published + self.config.publish_every

    def policy(self, version: int, data: bytes) -> None:
        if version > self._published:
            self._published = version
            self.store.publish_policy(self.run_id, version, data, self.clock())

    def evaluation(self, record: dict[str, Any]) -> None:
        self.store.add_eval(self.run_id, {**record, "time": self.clock()})
        self.store.update_run(self.run_id, summary={"eval_success": record.get("success_rate"),
                                                    "eval_reach": record.get("reach_rate"),
                                                    "eval_env_steps": record.get("env_steps")})

    def outbox(self) -> OutboxStats | None:
        """The state of the store's writer (held writes, outages), when the store is a buffered one."""
        return self.store.stats if isinstance(self.store, BufferedRunStore) else None

    def stopped(self, status: RunStatus) -> None:
        self.beat("driver", force=True)
        self.store.update_run(self.run_id, status=status, stopped_at=self.clock())


class NullRecorder(RunRecorder):
    """Records nothing: ``run_training`` called without a run store (library use, most tests)."""

    def __init__(self) -> None:
        pass

    def started(self, run_config: dict[str, Any], run_dir: str) -> None:
        pass

    def beat(self, worker: str, force: bool = False) -> None:
        pass

    def progress(self, record: dict[str, Any]) -> None:
        pass

    def policy_due(self, version: int) -> bool:
        return False

    def policy(self, version: int, data: bytes) -> None:
        pass

    def evaluation(self, record: dict[str, Any]) -> None:
        pass

    def outbox(self) -> OutboxStats | None:
        return None

    def stopped(self, status: RunStatus) -> None:
        pass
