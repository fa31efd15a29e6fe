"""Shared pytest set-up: the repository root on sys.path so the packages import from a checkout."""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


from collections.abc import Iterator  # noqa: E402

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def ray_cluster():
    """One real single-node Ray cluster (2 logical CPUs, loopback) shared by every Ray test of the session."""
    import ray

    from actors.cluster import local_ray

    if not ray.is_initialized():
        local_ray(2, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.fixture()
def one_torch_thread() -> Iterator[None]:
    """Tiny nets on a shared 2-core machine: one intra-op thread is an order of magnitude faster than two."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark what the fixtures show: a test on the shared Ray cluster is ``ray``, one on Redis ``redis``."""
    for item in items:
        fixtures = getattr(item, "fixturenames", ())
        if "ray_cluster" in fixtures:
            item.add_marker(pytest.mark.ray)
        if "redis_run_ids" in fixtures or "redis_store" in fixtures:
            item.add_marker(pytest.mark.redis)

