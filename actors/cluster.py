"""Starting or joining the Ray cluster of a run.

The local mode is a single-node Ray cluster started here (Ray 2.60 has no
``local_mode``): the same code path as a cluster run. It binds to loopback
and lets Ray choose free ports, so it never collides with a Redis server on
6379 (Ray's usual GCS port).
"""

from __future__ import annotations

import os

import ray

from actors.run_config import ClusterConfig


def start_ray(cluster: ClusterConfig, *, quiet: bool = True) -> dict[str, object]:
    """Join ``cluster.address`` (or RAY_ADDRESS), else start a local single-node cluster."""
    if ray.is_initialized():
        return {"address": "already initialised"}
    address = cluster.address or os.environ.get("RAY_ADDRESS", "")
    common = {"log_to_driver": not quiet, "configure_logging": True, "logging_level": "WARNING"}
    if address:
        ctx = ray.init(address=address, **common)
    else:
        ctx = ray.init(
            num_cpus=cluster.num_cpus or os.cpu_count() or 1,
            include_dashboard=False,
            _node_ip_address="127.0.0.1",
            **common,
        )
    return dict(ctx.address_info)


def stop_ray() -> None:
    if ray.is_initialized():
        ray.shutdown()
