"""One tiny training run going on in a background thread while the tests watch it from outside.

The run writes to the machine's real Redis (the test database) through a relay that a test can cut, so
one run serves every check that needs a running job: Redis dropping the connection and going away mid-run,
a real Prometheus scraping it, the dashboard in a real browser. (A training run is the slow part of each
check: on two shared cores one costs tens of seconds, most of them starting actors.)
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tests.runstore.store_helpers import TcpProxy, redis_url, tiny_run_settings, unique_run_id


LIVE_SETTINGS = [
    "limits.env_steps=1000000", "limits.minutes=6", "limits.eval_every=3", "limits.checkpoint_every=4",
    "store.heartbeat_seconds=0.2", "store.lost_after_seconds=120", "store.publish_every=2",
    "store.reconnect_min_seconds=0.05", "store.reconnect_max_seconds=0.5",
]
"""Runs until a test stops it (capped at six minutes), evaluates, checkpoints and publishes often."""


@dataclass
class LiveRun:
    run_id: str
    run_dir: Any
    """The run's RunDirectory (its files are the reference the store's records are checked against)."""
    metrics_port: int
    proxy: TcpProxy
    """The relay between the run's store and Redis."""
    stop: threading.Event
    ready: threading.Event
    """Set once the run has logged a few updates (there is something to see)."""
    thread: threading.Thread
    warnings: list[str] = field(default_factory=list)
    """What the run's store writer warned about."""
    events: dict[str, int] = field(default_factory=dict)
    """Fault name -> update at which the hook injected it."""
    result: list[Any] = field(default_factory=list)
    """The final Progress, or the exception that ended the run."""

    def finish(self, timeout: float = 180.0) -> Any:
        """Stop the run and wait for its end (final checkpoint, policy, evaluation, store flushed)."""
        self.stop.set()
        self.thread.join(timeout)
        assert not self.thread.is_alive(), "the run did not end"
        assert self.result and not isinstance(self.result[0], BaseException), self.result
        return self.result[0]


def free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def live_run(tmp_path: Path, faults: Callable[[LiveRun, Any], None], updates_before_ready: int = 4) -> Iterator[LiveRun]:
    """Start the run (``faults(run, progress)`` is called on every progress report), yield it, always end it."""
    from actors.run_config import load_run_config
    from actors.run_dir import RunDirectory
    from actors.wiring import Progress, run_training
    from runstore.buffered import BufferedRunStore
    from runstore.recorder import RunRecorder
    from runstore.redis_store import RedisRunStore

    port = free_port()
    config = load_run_config(None, [*tiny_run_settings(), *LIVE_SETTINGS, f"cluster.metrics_port={port}"])
    run_id = unique_run_id("live")
    run_dir = RunDirectory(tmp_path / run_id)
    run_dir.create(config)
    proxy = TcpProxy()
    run = LiveRun(run_id, run_dir, port, proxy, threading.Event(), threading.Event(), threading.Thread())
    store = BufferedRunStore(RedisRunStore(redis_url(proxy.port), socket_timeout=1.0), config.store,
                             run.warnings.append)

    def on_progress(p: Progress) -> None:
        faults(run, p)
        if p.updates >= updates_before_ready:
            run.ready.set()

    def train() -> None:
        try:
            run.result.append(run_training(config, run_dir, on_progress=on_progress, stop=run.stop,
                                           recorder=RunRecorder(store, run_id, config.store)))
        except BaseException as err:  # noqa: BLE001 - handed to the test
            run.result.append(err)
        finally:
            run.ready.set()
            if not proxy.is_up:  # the held writes must be able to leave
                proxy.up()
            store.close()

    run.thread = threading.Thread(target=train, daemon=True)
    run.thread.start()
    try:
        yield run
    finally:
        run.stop.set()
        run.thread.join(timeout=180)
        proxy.down()
