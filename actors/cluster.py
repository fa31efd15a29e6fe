"""Starting or joining the Ray cluster of a run.

The local mode is a single-node Ray cluster started here (Ray 2.60 has no
``local_mode``): the same code path as a cluster run. Every process of it
listens on loopback only (``local_ray``), Ray chooses free ports (so it never
collides with a Redis server on 6379, Ray's usual GCS port), and Ray's token
authentication is on (Ray's own default for a cluster that ``ray.init`` starts;
nothing here turns it off). What listens where: docs/OPERATIONS.md, "What a
run listens on".
"""

from __future__ import annotations

import ipaddress
import os
import socket
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import ray

from actors.run_config import ClusterConfig

LOOPBACK = "127.0.0.1"

SINGLE_MACHINE_SWITCH = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
"""Ray's switch between "this machine only" (0) and "nodes may join" (1, the default on Linux).

Ray 2.60 replaces a loopback ``_node_ip_address`` by the machine's routable address
(``services.resolve_ip_for_localhost``) unless the switch is 0, as on macOS and Windows; its GCS,
raylet and worker gRPC servers listen on 127.0.0.1 only when the node's address is exactly
127.0.0.1, and on every interface otherwise. Ray reads the switch once, when ``ray`` is imported
(``ray._private.ray_constants.ENABLE_RAY_CLUSTER``), so ``_single_machine`` sets both the
environment variable (inherited by the processes ``ray.init`` starts) and that constant, and puts
both back once the cluster is up (a later ``ray.init(address=...)`` of the same process must
announce a routable address again). ``tests/actors/test_local_cluster.py`` checks what listens.
"""


@contextmanager
def _single_machine() -> Iterator[None]:
    from ray._private import ray_constants

    env_before = os.environ.get(SINGLE_MACHINE_SWITCH)
    constant_before = ray_constants.ENABLE_RAY_CLUSTER
    os.environ[SINGLE_MACHINE_SWITCH] = "0"
    ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = constant_before
        if env_before is None:
            os.environ.pop(SINGLE_MACHINE_SWITCH, None)
        else:
            os.environ[SINGLE_MACHINE_SWITCH] = env_before


def local_ray(num_cpus: int, worker_niceness: int = 0, task_events_kept: int = 1000, **kwargs: Any) -> Any:
    """``ray.init`` of a single-node cluster whose every process listens on 127.0.0.1 only.

    Its actors run at ``worker_niceness`` (``ClusterConfig.worker_niceness``; Ray's default is 15), and its
    GCS keeps the events of the last ``task_events_kept`` tasks (``ClusterConfig.task_events_kept``).

    No dashboard (its HTTP server, the job API, is not started; Ray's dashboard process still runs
    with its usage-stats module and a metrics port, on loopback too). The tests' shared cluster
    (tests/conftest.py) is started by this function as well.
    """
    with _single_machine():
        # address="local": always a new cluster. Without it ray.init joins a cluster that `ray start` (or a
        # test's ray.cluster_utils.Cluster) left running on this machine, and then refuses num_cpus.
        return ray.init(address="local", num_cpus=num_cpus, include_dashboard=False, dashboard_host=LOOPBACK,
                        _node_ip_address=LOOPBACK, _system_config={"worker_niceness": worker_niceness,
                                                "task_events_max_num_task_in_gcs": task_events_kept},
                        **kwargs)


def start_ray(cluster: ClusterConfig, *, quiet: bool = True) -> dict[str, object]:
    """Join ``cluster.address`` (or RAY_ADDRESS), else start a local single-node cluster on loopback."""
    if ray.is_initialized():
        return {"address": "already initialised"}
    address = cluster.address or os.environ.get("RAY_ADDRESS", "")
    common = {"log_to_driver": not quiet, "configure_logging": True, "logging_level": "WARNING"}
    if address and _is_loopback(address) and not _gcs_beyond_loopback(address):
        # A cluster on this machine's loopback only (another local-mode run, or `ray start --node-ip-address
        # 127.0.0.1`): Ray would otherwise rewrite 127.0.0.1 to the host's network address, where
        # nothing listens, and retry for ever.
        with _single_machine():
            ctx = ray.init(address=address, _node_ip_address=LOOPBACK, **common)
    elif address:
        ctx = ray.init(address=address, **common)
    else:
        ctx = local_ray(cluster.num_cpus or os.cpu_count() or 1, cluster.worker_niceness, cluster.task_events_kept,
                        **common)
    return dict(ctx.address_info)


def _is_loopback(address: str) -> bool:
    """Whether a ``host:port`` address names this machine's loopback ("auto" and cluster names do not)."""
    host = address.rsplit(":", 1)[0].strip("[]") if ":" in address else ""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _gcs_beyond_loopback(address: str) -> bool:
    """Whether the GCS at a loopback ``address`` also listens on the host's network address (a usual head
    node, which Ray joins by that address) rather than on loopback only (the local mode)."""
    from ray._private.services import node_ip_address_from_perspective

    port = int(address.rsplit(":", 1)[1])
    try:
        with socket.create_connection((node_ip_address_from_perspective(), port), timeout=2.0):
            return True
    except OSError:
        return False


def stop_ray() -> None:
    if ray.is_initialized():
        ray.shutdown()
