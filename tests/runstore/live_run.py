"""A tiny training run going on in a background thread while a test watches it (Prometheus, the dashboard)."""

from __future__ import annotations

import socket
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from store_helpers import tiny_run_settings

LIVE_SETTINGS = ["limits.env_steps=1000000", "limits.minutes=3", "limits.eval_every=3", "limits.checkpoint_every=20",
                 "store.heartbeat_seconds=0.5", "store.publish_every=2"]
"""Runs until the test stops it (capped at three minutes), evaluates and publishes often."""


@dataclass
class LiveRun:
    run_id: str
    store_root: Path
    metrics_port: int
    stop: threading.Event
    first_updates: threading.Event
    """Set once the run has logged a few updates (there is something to see)."""
    thread: threading.Thread
    error: list[BaseException]


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def live_run(tmp_path: Path, run_id: str = "live", updates_before_ready: int = 4) -> Iterator[LiveRun]:
    from actors.run_config import load_run_config
    from actors.run_dir import RunDirectory
    from actors.wiring import Progress, run_training
    from runstore.buffered import BufferedRunStore
    from runstore.local import LocalRunStore
    from runstore.recorder import RunRecorder

    port = free_port()
    config = load_run_config(None, [*tiny_run_settings(), *LIVE_SETTINGS, f"cluster.metrics_port={port}"])
    run_dir = RunDirectory(tmp_path / run_id)
    run_dir.create(config)
    store = BufferedRunStore(LocalRunStore(tmp_path), config.store)
    stop, ready = threading.Event(), threading.Event()
    errors: list[BaseException] = []

    def on_progress(p: Progress) -> None:
        if p.updates >= updates_before_ready:
            ready.set()

    def train() -> None:
        try:
            run_training(config, run_dir, on_progress=on_progress, stop=stop,
                         recorder=RunRecorder(store, run_id, config.store))
        except BaseException as err:  # noqa: BLE001 - handed to the test
            errors.append(err)
        finally:
            ready.set()
            store.close()

    thread = threading.Thread(target=train, daemon=True)
    thread.start()
    run = LiveRun(run_id, tmp_path, port, stop, ready, thread, errors)
    try:
        yield run
    finally:
        stop.set()
        thread.join(timeout=120)
