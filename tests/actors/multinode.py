"""Several Ray nodes on this machine (``ray.cluster_utils.Cluster``, each node its own raylet and object store
on loopback) and a training run on them, in a process of its own: the test session's single-node cluster
cannot share a process with it. Each case prints one JSON line of what it saw; tests/actors/test_multinode.py
asserts on it.

    python -m tests.actors.multinode spread-loss-join OUT_DIR
    python -m tests.actors.multinode loss-without-capacity OUT_DIR
    python -m tests.actors.multinode gcs-restart OUT_DIR
    python -m tests.actors.multinode local-beside-cluster OUT_DIR
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"  # every node on 127.0.0.1 (actors.cluster, "SINGLE_MACHINE")

import ray  # noqa: E402
from ray.cluster_utils import Cluster  # noqa: E402

from actors.cluster import LOOPBACK  # noqa: E402
from actors.run_config import RunConfig, load_run_config, scenario_config  # noqa: E402
from actors.run_dir import RunDirectory  # noqa: E402
from actors.wiring import ActorNames, Progress, run_training  # noqa: E402
from learner.checkpoint import latest_checkpoint, load_checkpoint  # noqa: E402

_STARTED: list[Cluster] = []  # shut down before the case's Redis keys are dropped (the GCS writes until then)

PLACED = ["placement.learner=learner", "placement.rollout=rollout", "placement.evaluation=learner"]
"""The roles' resources: the learner, the weight store and the evaluations on the head, rollouts on workers."""


def _node(cluster: Cluster | None, resources: dict[str, float], cpus: float, **args: Any) -> Any:
    common = {"num_cpus": cpus, "resources": resources, "node_ip_address": LOOPBACK,
              "object_store_memory": 80 * 1024 * 1024}
    if cluster is None:
        _STARTED.append(Cluster(initialize_head=True, head_node_args={**common, "include_dashboard": False, **args}))
        return _STARTED[-1]
    return cluster.add_node(**common, **args)


def _actor_nodes(run: str) -> dict[str, dict[str, str]]:
    """Every actor the run named (alive, dead or waiting for a node) -> its state and the node id it ran on."""
    table = ray._private.state.actors()
    return {a["Name"]: {"state": a["State"], "node": a["Address"]["NodeID"]}
            for a in table.values() if a["Name"].startswith(run + ":")}


@dataclass
class Training:
    """A run in a thread (Ray's node processes must be started and stopped from the main thread, which
    installs signal handlers); ``reached`` is set once ``at_update`` updates are done."""

    config: RunConfig
    run_dir: RunDirectory
    at_update: int
    reached: threading.Event = field(default_factory=threading.Event)
    updates_at: list[tuple[float, int]] = field(default_factory=list)  # (monotonic time, updates) per progress record
    final: list[Progress] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    stop: threading.Event = field(default_factory=threading.Event)  # ends the run early (as Ctrl-C does)

    def __post_init__(self) -> None:
        self.thread = threading.Thread(target=self._train)
        self.thread.start()
        if not self.reached.wait(300.0):
            raise TimeoutError(f"the run made no {self.at_update} updates within 300 s")

    def _progress(self, p: Progress) -> None:
        self.updates_at.append((time.monotonic(), p.updates))
        if p.updates >= self.at_update:
            self.reached.set()

    def _train(self) -> None:
        try:
            self.final.append(run_training(self.config, self.run_dir, on_progress=self._progress, stop=self.stop))
        except Exception as err:  # noqa: BLE001 - reported in the case's record, asserted on by the test
            self.errors.append(f"{type(err).__name__}: {err}")
            self.reached.set()

    def finish(self, timeout: float = 300.0) -> None:
        self.thread.join(timeout)
        if self.thread.is_alive():
            raise TimeoutError(f"the run did not finish within {timeout:g} s")

    def updates_between(self, start: float, end: float = float("inf")) -> int:
        return sum(1 for t, _ in self.updates_at if start < t < end)


def _newest_workers(placed: dict[str, dict[str, str]]) -> dict[int, dict[str, str]]:
    """Rollout worker id -> its newest incarnation's state and node (``<run>:rollout:<id>[#<generation>]``)."""
    newest: dict[int, tuple[int, dict[str, str]]] = {}
    for name, where in placed.items():
        if ":rollout:" not in name:
            continue
        worker, _, generation = name.rsplit(":", 1)[1].partition("#")
        gen = int(generation or 0)
        if int(worker) not in newest or gen > newest[int(worker)][0]:
            newest[int(worker)] = (gen, where)
    return {worker: where for worker, (_, where) in sorted(newest.items())}


def _config(*extra: str) -> RunConfig:
    return load_run_config(scenario_config("arena-1b2a-10"), ["limits.eval_every=5", "limits.eval_episodes=20",
                                                              "limits.checkpoint_every=5", *extra])


def _counted(run_dir: RunDirectory, config: RunConfig) -> dict[str, Any]:
    ckpt = latest_checkpoint(run_dir.checkpoints)
    counters = load_checkpoint(ckpt)["counters"] if ckpt is not None else {}
    return {"checkpoint_counters": counters, "batch_env_steps": config.rollout.env_steps_per_batch,
            "evals": [r["success_rate"] for r in run_dir.read_jsonl("eval.jsonl")]}


def _progress_of(run: Training) -> dict[str, Any]:
    final = run.final[0] if run.final else None
    return {"errors": run.errors, **({} if final is None else {
        "updates": final.updates, "env_steps": final.env_steps, "dropped_batches": final.dropped_batches,
        "worker_restarts": final.worker_restarts, "learner_restarts": final.learner_restarts,
        "store_restarts": final.store_restarts}), **_counted(run.run_dir, run.config)}


def _start(name: str, out: Path, *settings: str, rollout_nodes: int, at_update: int,
           **head_args: Any) -> tuple[Cluster, list[Any], Training]:
    """A head offering ``learner`` and ``rollout_nodes`` nodes offering ``rollout`` (one CPU each), the driver
    connected, and the arena recipe training on them (placed by PLACED) up to ``at_update`` updates."""
    head = _node(None, {"learner": 1}, 1, **head_args)
    workers = [_node(head, {"rollout": 1}, 1) for _ in range(rollout_nodes)]
    ray.init(address=head.address, _node_ip_address=LOOPBACK, log_to_driver=False)
    config = _config(*PLACED, *settings)
    run_dir = RunDirectory(out / name)
    run_dir.create(config)
    return head, workers, Training(config, run_dir, at_update)


def spread_loss_join(out: Path) -> dict[str, Any]:
    """Two rollout nodes of one CPU each and three rollout workers of one CPU: two run, one waits for room. At
    update 12 one rollout node is removed: its worker dies, and so does the waiting one when Ray had queued it
    at that node's raylet; their replacements wait. 5-60 s later (once the other worker has fed two updates) a
    third rollout node with two CPUs joins and takes what waits."""
    head, (first, second), run = _start("spread", out, "rollout.num_workers=3", "rollout.num_cpus=1",
                                        "limits.env_steps=10240000", rollout_nodes=2, at_update=12)
    names = ActorNames("spread")
    nodes = {"head": head.head_node.node_id, "first": first.node_id, "second": second.node_id}
    placed_before = _actor_nodes(names.run)
    lost = next(int(name.rsplit(":", 1)[1]) for name, where in placed_before.items()
                if ":rollout:" in name and where["node"] == first.node_id and where["state"] == "ALIVE")
    head.remove_node(first)
    removed = time.monotonic()
    # 5 s without the node, longer on a loaded machine until the other worker has fed two updates (at most 60 s).
    while time.monotonic() - removed < 5.0 or (run.updates_between(removed) < 2 and time.monotonic() - removed < 60.0):
        time.sleep(0.2)
    placed_while_waiting = _actor_nodes(names.run)
    nodes["third"] = _node(head, {"rollout": 1}, 2).node_id
    joined = time.monotonic()

    def waiting() -> bool:
        return any(where["state"] != "ALIVE" for where in _newest_workers(_actor_nodes(names.run)).values())

    while waiting() and run.thread.is_alive() and time.monotonic() - joined < 120.0:
        time.sleep(0.2)
    all_alive = time.monotonic() - joined
    placed_after_join = _actor_nodes(names.run)
    # Ten more updates with every worker placed, then the run ends (its budget is out of reach on purpose).
    while run.updates_between(joined + all_alive) < 10 and run.thread.is_alive() and time.monotonic() - joined < 240.0:
        time.sleep(0.2)
    run.stop.set()
    run.finish()
    return {"nodes": nodes, "lost_worker": lost, "placed_before_loss": placed_before,
            "placed_while_waiting": placed_while_waiting, "placed_after_join": placed_after_join,
            "workers_after_join": {str(k): v for k, v in _newest_workers(placed_after_join).items()},
            "placed_at_end": _actor_nodes(names.run),
            "seconds_from_join_to_all_workers_alive": all_alive,
            "updates_between_loss_and_join": run.updates_between(removed, joined),
            "updates_after_join": run.updates_between(joined), **_progress_of(run)}


def loss_without_capacity(out: Path) -> dict[str, Any]:
    """One rollout node, removed at update 5, and no other joins: the run says what its worker waits for and
    ends after ``cluster.capacity_wait_seconds`` with a checkpoint."""
    head, (only,), run = _start("stranded", out, "rollout.num_workers=1", "limits.env_steps=1024000",
                                "cluster.capacity_wait_seconds=15", rollout_nodes=1, at_update=5)
    head.remove_node(only)
    removed = time.monotonic()
    run.finish(timeout=120.0)
    return {"seconds_from_loss_to_end": time.monotonic() - removed, "updates_after_loss": run.updates_between(removed),
            "max_queued_batches": run.config.rollout.max_queued_batches,
            **_progress_of(run)}


def local_beside_cluster(out: Path) -> dict[str, Any]:
    """A local-mode run's cluster while another cluster runs on this machine (a `ray start` head, here a test's
    Cluster, which leaves its address where a bare ``ray.init()`` looks): a cluster of its own, not that one."""
    head = _node(None, {"learner": 1}, 1)
    child = subprocess.run([sys.executable, "-c", "import ray; from actors.cluster import local_ray; local_ray(1); "
                            "print(ray.get_runtime_context().gcs_address); ray.shutdown()"],
                           capture_output=True, text=True, timeout=120)
    return {"other_cluster": head.address, "returncode": child.returncode,
            "local_cluster": child.stdout.strip().splitlines()[-1] if child.stdout.strip() else "",
            "stderr_tail": child.stderr[-500:]}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind((LOOPBACK, 0))
        return int(s.getsockname()[1])


def gcs_restart(out: Path) -> dict[str, Any]:
    """A head whose GCS keeps its tables in the external Redis (Ray's GCS fault tolerance, as KubeRay sets it
    up): the GCS process is killed at update 5 and started again 5-30 s later (once the run has made two updates
    without it), on the same port, while the run goes on."""
    namespace = f"sosmarl-test-{uuid.uuid4().hex[:12]}"
    os.environ["RAY_REDIS_ADDRESS"] = os.environ.get("SOSMARL_TEST_REDIS", "127.0.0.1:6379")
    os.environ["RAY_external_storage_namespace"] = namespace
    head, _, run = _start("gcs", out, "rollout.num_workers=1", "limits.env_steps=61440", rollout_nodes=1,
                          at_update=5, gcs_server_port=_free_port())
    head.head_node.kill_gcs_server()
    killed = time.monotonic()
    # Down for 5 s, longer on a loaded machine until the run has made two updates without it (at most 30 s).
    while time.monotonic() - killed < 5.0 or (run.updates_between(killed) < 2 and time.monotonic() - killed < 30.0):
        time.sleep(0.2)
    head.head_node.start_gcs_server()
    restarted = time.monotonic()
    run.finish()
    return {"updates_during_outage": run.updates_between(killed, restarted), "outage_seconds": restarted - killed,
            "updates_after_restart": run.updates_between(restarted), "redis_namespace": namespace,
            **_progress_of(run)}


def _drop_namespace(namespace: str) -> None:
    import redis

    host, port = os.environ["RAY_REDIS_ADDRESS"].rsplit(":", 1)
    client = redis.Redis(host=host, port=int(port))
    for key in client.scan_iter(f"*{namespace}*"):
        client.delete(key)


def main(argv: list[str]) -> int:
    case, out = argv[0], Path(argv[1])
    cases = {"spread-loss-join": spread_loss_join, "loss-without-capacity": loss_without_capacity,
             "gcs-restart": gcs_restart, "local-beside-cluster": local_beside_cluster}
    try:
        seen = cases[case](out)
    finally:
        ray.shutdown()
        for cluster in _STARTED:
            cluster.shutdown()
        namespace = os.environ.get("RAY_external_storage_namespace")
        if namespace:
            _drop_namespace(namespace)
    print(json.dumps(seen), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
