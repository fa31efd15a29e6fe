"""The Redis backend over TLS (``rediss://``) against a real TLS-only redis-server on a free loopback port.

The server presents the test-only certificate of the wire tests (``tests/wire/tls``: CN localhost, SAN
127.0.0.1, self-signed), so the same file is the CA the client trusts.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from runstore.base import RunStatus
from tests.runstore.private_redis import free_port, private_redis, running_record

pytestmark = pytest.mark.redis

TLS = Path(__file__).resolve().parents[1] / "wire" / "tls"
CERT, KEY = TLS / "cert.pem", TLS / "key.pem"


@pytest.fixture(scope="module")
def tls_redis() -> Iterator[int]:
    port = free_port()
    # --port 0: no plain-text listener at all; clients need not present a certificate of their own.
    with private_redis(port, "--port", "0", "--tls-port", str(port), "--tls-cert-file", str(CERT),
                       "--tls-key-file", str(KEY), "--tls-ca-cert-file", str(CERT), "--tls-auth-clients", "no"):
        yield port


def test_a_rediss_url_with_the_servers_ca_stores_and_reads_runs_and_policies(tls_redis: int) -> None:
    from runstore.redis_store import RedisRunStore
    from runstore.url import open_store

    url = f"rediss://127.0.0.1:{tls_redis}/0?ssl_ca_certs={CERT}"
    store = open_store(url, Path("unused-local-root"))
    assert isinstance(store, RedisRunStore)
    store.ping()
    store.put_run(running_record("tls-run"))
    store.publish_policy("tls-run", 3, b"weights-over-tls", at=time.time())
    again = RedisRunStore(url)
    record = again.run("tls-run")
    assert record is not None and record.status is RunStatus.RUNNING
    latest = again.latest_policy("tls-run")
    assert latest is not None and latest.version == 3 and latest.data == b"weights-over-tls"
    store.close()
    again.close()


def test_tls_without_the_ca_or_in_plain_text_is_refused_with_a_one_line_error(tls_redis: int) -> None:
    from runstore.base import StoreUnavailable
    from runstore.redis_store import RedisRunStore

    # The system trust store does not hold the self-signed test CA: the handshake fails.
    with pytest.raises(StoreUnavailable, match="(?i)certificate|ssl") as err:
        RedisRunStore(f"rediss://127.0.0.1:{tls_redis}/0", socket_timeout=2.0).ping()
    assert "\n" not in str(err.value)
    # A plain-text client to the TLS port gets no Redis reply.
    with pytest.raises(StoreUnavailable):
        RedisRunStore(f"redis://127.0.0.1:{tls_redis}/0", socket_timeout=2.0).ping()
