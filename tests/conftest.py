"""Shared pytest set-up: the session's Ray cluster, one torch thread, and the markers the fixtures imply.

The packages import from the editable install (``scripts/setup.sh``) and the test helpers by package path
(``tests.wire.wire_helpers``): ``scripts/test.sh`` runs ``python -m pytest`` from the repository root, which
puts the root on ``sys.path``, and the suite runs in pytest's ``importlib`` mode (pyproject.toml), so nothing
here edits ``sys.path``.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest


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

