"""Helpers of the run-store tests: the real Redis server of this machine (a database number of their own)
and a TCP relay to it that a test can cut."""

from __future__ import annotations

import os
import socket
import threading
import uuid
from collections.abc import Iterator

import pytest

REDIS_HOST, REDIS_PORT = "127.0.0.1", 6379
TEST_DB = int(os.environ.get("SOSMARL_TEST_REDIS_DB", "13"))
"""Nothing else on this machine uses it; tests delete every key they wrote."""


def redis_url(port: int = REDIS_PORT, db: int = TEST_DB) -> str:
    return f"redis://{REDIS_HOST}:{port}/{db}"


def require_redis() -> None:
    try:
        with socket.create_connection((REDIS_HOST, REDIS_PORT), timeout=1):
            pass
    except OSError:
        pytest.skip(f"no Redis server on {REDIS_HOST}:{REDIS_PORT} (the run-store Redis tests need one)")


def unique_run_id(name: str) -> str:
    return f"test-{name}-{uuid.uuid4().hex[:8]}"


class TcpProxy:
    """A loopback TCP relay to Redis that a test can take down and bring back: Redis "going away" without
    stopping the machine's shared server."""

    def __init__(self, target: tuple[str, int] = (REDIS_HOST, REDIS_PORT)) -> None:
        self.target = target
        self.port = 0
        self._lock = threading.Lock()
        self._sockets: list[socket.socket] = []
        self._listener: socket.socket | None = None
        self.up()

    def up(self) -> None:
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind((REDIS_HOST, self.port))
        listener.listen(16)
        self.port = listener.getsockname()[1]
        self._listener = listener
        threading.Thread(target=self._accept, args=(listener,), daemon=True).start()

    @property
    def is_up(self) -> bool:
        return self._listener is not None

    def down(self) -> None:
        """Refuse new connections and cut every open one."""
        with self._lock:
            listener, self._listener = self._listener, None
            sockets, self._sockets = self._sockets, []
        for sock in ([listener] if listener else []) + sockets:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            sock.close()

    def _accept(self, listener: socket.socket) -> None:
        while True:
            try:
                client, _ = listener.accept()
            except OSError:
                return
            try:
                server = socket.create_connection(self.target, timeout=2)
            except OSError:
                client.close()
                continue
            with self._lock:
                self._sockets += [client, server]
            for a, b in ((client, server), (server, client)):
                threading.Thread(target=_pipe, args=(a, b), daemon=True).start()


def _pipe(src: socket.socket, dst: socket.socket) -> None:
    try:
        while data := src.recv(65536):
            dst.sendall(data)
    except OSError:
        pass
    finally:
        for sock in (src, dst):
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass


def tiny_run_settings() -> list[str]:
    """The tiny training config of tests/actors/test_service.py (one definition of "a run of seconds")."""
    import importlib.util
    import sys
    from pathlib import Path

    name = "sosmarl_test_service_settings"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, Path(__file__).parents[1] / "actors" / "test_service.py")
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        sys.modules[name] = module
    return list(sys.modules[name].TINY)


def kill_test_db_clients(db: int = TEST_DB) -> int:
    """CLIENT KILL every connection on the test database (other databases' clients are left alone)."""
    import redis

    admin = redis.Redis(host=REDIS_HOST, port=REDIS_PORT)
    killed = 0
    for client in admin.client_list():
        if int(client["db"]) == db:
            killed += admin.execute_command("CLIENT", "KILL", "ID", client["id"])
    admin.close()
    return killed
