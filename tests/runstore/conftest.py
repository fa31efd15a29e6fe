"""Fixtures of the run-store tests."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.runstore.store_helpers import redis_url, require_redis


@pytest.fixture
def redis_run_ids() -> Iterator[list[str]]:
    """Run ids a test writes to the test database; every key of those runs is deleted afterwards."""
    require_redis()
    run_ids: list[str] = []
    yield run_ids
    from runstore.redis_store import RedisRunStore

    cleaner = RedisRunStore(redis_url())
    for run_id in run_ids:
        cleaner.delete_run(run_id)
    cleaner.close()
