"""The Redis backend against a real password-protected server (a private redis-server on a free port)."""

from __future__ import annotations

import shutil
import socket
import subprocess
import time
from collections.abc import Iterator

import pytest

from runstore.base import RunRecord, RunStatus

SECRET = "s3cret-pw"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def protected_redis() -> Iterator[int]:
    binary = shutil.which("redis-server")
    if binary is None:
        pytest.skip("redis-server is not installed")
    port = _free_port()
    proc = subprocess.Popen(
        [binary, "--port", str(port), "--bind", "127.0.0.1", "--requirepass", SECRET, "--save", "", "--appendonly", "no"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                break
            except OSError:
                time.sleep(0.05)
        yield port
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def _record(run_id: str) -> RunRecord:
    return RunRecord(run_id=run_id, config={"scenario": "arena-1b2a-10"}, status=RunStatus.RUNNING,
                     started_at=time.time(), stopped_at=None, host="test", run_dir="runs/x")


def test_password_in_the_url_or_the_environment_opens_the_store(
    protected_redis: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    from runstore.redis_store import PASSWORD_ENV, RedisRunStore

    store = RedisRunStore(f"redis://:{SECRET}@127.0.0.1:{protected_redis}/0")
    store.ping()
    store.put_run(_record("auth-url"))
    assert store.run("auth-url") is not None and SECRET not in store.description
    store.close()
    monkeypatch.setenv(PASSWORD_ENV, SECRET)
    from_env = RedisRunStore(f"redis://127.0.0.1:{protected_redis}/0")
    assert from_env.run("auth-url") is not None
    from_env.close()


def test_a_wrong_or_missing_password_is_refused(protected_redis: int, monkeypatch: pytest.MonkeyPatch) -> None:
    from runstore.base import StoreUnavailable
    from runstore.redis_store import PASSWORD_ENV, RedisRunStore

    monkeypatch.delenv(PASSWORD_ENV, raising=False)
    for url in (f"redis://127.0.0.1:{protected_redis}/0", f"redis://:wrong@127.0.0.1:{protected_redis}/0"):
        with pytest.raises(StoreUnavailable, match="(?i)auth|password") as err:
            RedisRunStore(url).ping()
        assert SECRET not in str(err.value)
