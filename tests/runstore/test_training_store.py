"""A real training run writes its run store; Redis drops the connection and goes away in the middle of it."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import redis
from store_helpers import TcpProxy, redis_url, tiny_run_settings, unique_run_id

from actors.run_config import load_run_config
from actors.run_dir import RunDirectory
from actors.wiring import Progress, run_training
from runstore.base import RunStatus
from runstore.buffered import BufferedRunStore
from runstore.local import LocalRunStore
from runstore.recorder import RunRecorder
from runstore.redis_store import RedisRunStore
from sosmarl.cli import main

TINY = [
    *tiny_run_settings(), "limits.checkpoint_every=4", "limits.eval_every=4",
    "store.heartbeat_seconds=0.2", "store.lost_after_seconds=30", "store.publish_every=3",
    "store.reconnect_min_seconds=0.05", "store.reconnect_max_seconds=0.5",
]


def _kill_test_db_clients(db: int) -> int:
    """CLIENT KILL every connection on the test database (other databases' clients are left alone)."""
    admin = redis.Redis(host="127.0.0.1", port=6379)
    killed = 0
    for client in admin.client_list():
        if int(client["db"]) == db and client["name"] != "admin":
            killed += admin.execute_command("CLIENT", "KILL", "ID", client["id"])
    admin.close()
    return killed


def test_run_survives_a_killed_connection_and_an_outage(ray_cluster: object, tmp_path: Path,
                                                        redis_run_ids: list[str]) -> None:
    run_id = unique_run_id("train")
    redis_run_ids.append(run_id)
    config = load_run_config(None, [*TINY, "limits.env_steps=480"])
    run_dir = RunDirectory(tmp_path / run_id)
    run_dir.create(config)
    proxy = TcpProxy()
    warnings: list[str] = []
    store = BufferedRunStore(RedisRunStore(redis_url(proxy.port), socket_timeout=1.0), config.store, warnings.append)
    events: dict[str, int] = {}
    db = int(redis_url().rsplit("/", 1)[1])

    def faults(p: Progress) -> None:
        if p.updates >= 2 and "killed" not in events:
            events["killed"] = _kill_test_db_clients(db)  # the store's connection is dropped mid-run
        elif p.updates >= 4 and "down" not in events:
            proxy.down()  # then Redis goes away for a while
            events["down"] = p.updates
        elif p.updates >= 9 and "up" not in events:
            proxy.up()
            events["up"] = p.updates

    progress = run_training(config, run_dir, on_progress=faults, recorder=RunRecorder(store, run_id, config.store))
    proxy.up() if "up" not in events else None
    store.close()
    assert events.get("killed", 0) >= 1 and "down" in events and "up" in events, events
    assert any("unavailable" in w for w in warnings) and any("is back" in w for w in warnings), warnings
    assert progress.env_steps >= 480  # training went on through both faults

    direct = RedisRunStore(redis_url())
    record = direct.run(run_id)
    assert record is not None and record.status is RunStatus.FINISHED and record.stopped_at is not None
    assert record.summary["updates"] == progress.updates and record.summary["env_steps"] == progress.env_steps
    # nothing lost: every update's progress record and every evaluation arrived, in order
    assert [r["updates"] for r in direct.progress(run_id)] == [r["updates"] for r in run_dir.read_jsonl("metrics.jsonl")]
    assert len(direct.evals(run_id)) == len(run_dir.read_jsonl("eval.jsonl")) >= 1
    assert {"driver", "learner", "rollout-0", "rollout-1"} <= set(direct.heartbeats(run_id))
    final = direct.latest_policy(run_id)
    assert final is not None and final.version >= progress.policy_version  # the final one, after the update in flight
    assert final.data == run_dir.policy_path.read_bytes()
    direct.close()
    proxy.down()


def test_sosmarl_runs_lists_a_finished_and_a_lost_run(tmp_path: Path, capsys: object) -> None:
    store = LocalRunStore(tmp_path)
    from runstore.base import RunRecord

    now = time.time()
    for run_id, status, beat in (("done", RunStatus.FINISHED, now - 500), ("crashed", RunStatus.RUNNING, now - 500),
                                 ("live", RunStatus.RUNNING, now - 1)):
        store.put_run(RunRecord(run_id, status, now - 600, "h", str(tmp_path / run_id), {"scenario": "close-1b2a-10"},
                                lost_after_seconds=60, summary={"env_steps": 1234, "success_rate": 0.5}))
        store.heartbeat(run_id, "driver", beat)
    store.add_eval("done", {"env_steps": 1234, "success_rate": 0.75, "reach_rate": 0.8, "episodes": 20})
    assert main(["runs", "--run-store", str(tmp_path)]) == 0
    lines = {line.split()[0]: line.split() for line in capsys.readouterr().out.splitlines()[1:]}
    assert lines["done"][1] == "finished" and lines["crashed"][1] == "lost" and lines["live"][1] == "running"
    assert lines["done"][3] == "1,234" and lines["done"][4] == "50%"
    assert main(["runs", "--run-store", str(tmp_path), "show", "crashed"]) == 0
    out = capsys.readouterr().out
    assert "run crashed: lost (stored status running)" in out and "driver" in out
    assert main(["runs", "--run-store", str(tmp_path), "show", "done"]) == 0
    assert "success 75%" in capsys.readouterr().out
    assert main(["runs", "--run-store", str(tmp_path), "show", "nope"]) == 2
    assert "no run 'nope'" in capsys.readouterr().err
