"""The Redis backend against a real password-protected server (a private redis-server on a free port)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.runstore.private_redis import free_port, private_redis, running_record

pytestmark = pytest.mark.redis

SECRET = "s3cret-pw"


@pytest.fixture(scope="module")
def protected_redis() -> Iterator[int]:
    port = free_port()
    with private_redis(port, "--port", str(port), "--requirepass", SECRET):
        yield port


def test_password_in_the_url_or_the_environment_opens_the_store(
    protected_redis: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    from runstore.redis_store import PASSWORD_ENV, RedisRunStore

    store = RedisRunStore(f"redis://:{SECRET}@127.0.0.1:{protected_redis}/0")
    store.ping()
    store.put_run(running_record("auth-url"))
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
