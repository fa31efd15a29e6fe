"""The service on several Ray nodes of one machine (tests/actors/multinode.py, each case in its own process):
roles placed by resource, a rollout node lost and another joining, a run stranded without rollout nodes, and
the head's GCS killed and restarted with its tables in Redis."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from tests.project import ROOT

pytestmark = [pytest.mark.ray, pytest.mark.slow]


def _case(name: str, out: Path) -> tuple[dict[str, Any], str]:
    done = subprocess.run([sys.executable, "-m", "tests.actors.multinode", name, str(out)], cwd=ROOT,
                          capture_output=True, text=True, timeout=420)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1]), done.stderr


def _whole(seen: dict[str, Any]) -> None:
    """No batch counted twice or lost from the count: the checkpoint's env steps are its updates' batches."""
    counters = seen["checkpoint_counters"]
    assert counters["env_steps"] == counters["updates"] * seen["batch_env_steps"]
    assert counters["updates"] == seen["updates"] and counters["env_steps"] == seen["env_steps"]


def test_roles_spread_workers_wait_for_room_and_a_joining_node_takes_them_and_the_run_learns(tmp_path: Path) -> None:
    seen, _ = _case("spread-loss-join", tmp_path)
    nodes, lost = seen["nodes"], seen["lost_worker"]
    before = {name.split(":", 1)[1]: where for name, where in seen["placed_before_loss"].items()}
    assert before["learner"]["node"] == before["weights"]["node"] == nodes["head"]  # placement.learner: the head
    running = {k: w["node"] for k, w in before.items() if k.startswith("rollout") and w["state"] == "ALIVE"}
    assert sorted(running.values()) == sorted([nodes["first"], nodes["second"]])  # one per rollout node
    spare = next(k for k, w in before.items() if k.startswith("rollout") and w["state"] != "ALIVE")
    assert before[spare]["state"] == "PENDING_CREATION"  # rollout.num_workers=3 asks for more than fits
    assert seen["placed_while_waiting"][f"spread:rollout:{lost}#1"]["state"] == "PENDING_CREATION"  # no room: it waits
    after = seen["workers_after_join"]  # each worker id's newest incarnation
    assert sorted(after) == ["0", "1", "2"] and all(w["state"] == "ALIVE" for w in after.values()), after
    on_third = [w for w in after.values() if w["node"] == nodes["third"]]
    assert len(on_third) == 2 and sum(w["node"] == nodes["second"] for w in after.values()) == 1  # the joiner took two
    # the lost worker's replacement, plus the waiting one where Ray had queued it at the lost node
    assert seen["worker_restarts"] in (1, 2) and not seen["errors"]
    assert seen["updates_between_loss_and_join"] > 0 and seen["updates_after_join"] > 0  # the run went on
    _whole(seen)
    assert seen["evals"][-1] == 1.0  # the arena learned, as on one node


def test_a_run_whose_rollout_nodes_are_all_gone_says_so_and_ends_with_a_checkpoint(tmp_path: Path) -> None:
    seen, stderr = _case("loss-without-capacity", tmp_path)
    assert len(seen["errors"]) == 1 and seen["errors"][0].startswith("CapacityLostError: no node could hold")
    assert "no node with 0.5 CPU free and the resource 'rollout' is left" in stderr
    # cluster.capacity_wait_seconds=15 counts from the last batch back, a moment before the node went; the
    # batches that had reached the learner's node before may still be learned (the update in flight and the
    # queue, rollout.max_queued_batches), nothing after them
    assert 10.0 <= seen["seconds_from_loss_to_end"] < 60.0
    assert seen["updates_after_loss"] <= 1 + seen["max_queued_batches"]
    assert seen["checkpoint_counters"]["updates"] >= 5  # the final checkpoint after the loss
    assert seen["checkpoint_counters"]["env_steps"] == seen["checkpoint_counters"]["updates"] * seen["batch_env_steps"]


def test_the_run_outlives_a_gcs_restart_with_its_tables_in_redis(tmp_path: Path) -> None:
    import redis

    seen, _ = _case("gcs-restart", tmp_path)
    assert not seen["errors"] and seen["updates"] == 60
    assert seen["updates_during_outage"] > 0 and seen["updates_after_restart"] > 0
    assert seen["worker_restarts"] == seen["learner_restarts"] == seen["store_restarts"] == 0
    _whole(seen)
    assert not list(redis.Redis().scan_iter(f"*{seen['redis_namespace']}*"))  # the test's GCS tables are gone


def test_a_local_run_starts_its_own_cluster_beside_another_on_this_machine(tmp_path: Path) -> None:
    seen, _ = _case("local-beside-cluster", tmp_path)
    assert seen["returncode"] == 0, seen["stderr_tail"]
    assert seen["local_cluster"] and seen["local_cluster"] != seen["other_cluster"]
