"""The run-store contract, for both backends (files in a temporary folder; the machine's real Redis)."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from runstore.base import RunRecord, RunStatus, RunStore
from runstore.buffered import BufferedRunStore
from runstore.config import RunStoreConfig
from runstore.local import LocalRunStore
from runstore.url import StoreSpecError, check_spec, open_store
from sosmarl.cli import main
from tests.runstore.store_helpers import TcpProxy, redis_url, unique_run_id
from tests.waiting import wait_until


@pytest.fixture(params=["local", pytest.param("redis", marks=pytest.mark.redis)])
def store(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[RunStore]:
    if request.param == "local":
        yield LocalRunStore(tmp_path)
        return
    run_ids = request.getfixturevalue("redis_run_ids")
    from runstore.redis_store import RedisRunStore

    backend = RedisRunStore(redis_url())
    backend.test_run_ids = run_ids  # type: ignore[attr-defined]
    yield backend
    backend.close()


def _new_run(store: RunStore, name: str, started_at: float | None = None) -> str:
    run_id = unique_run_id(name)
    getattr(store, "test_run_ids", []).append(run_id)
    store.put_run(RunRecord(run_id, RunStatus.RUNNING, started_at or time.time(), "host-a", f"/runs/{run_id}",
                            config={"scenario": "close-1b2a-10", "seed": 3}, lost_after_seconds=30.0))
    return run_id


def test_registry_heartbeats_and_lost_runs(store: RunStore) -> None:
    first = _new_run(store, "a", started_at=time.time() - 100)
    second = _new_run(store, "b")
    assert [r.run_id for r in store.runs() if r.run_id in (first, second)] == [first, second]
    store.update_run(first, summary={"env_steps": 10, "success_rate": 0.5})
    store.update_run(first, summary={"env_steps": 20})
    record = store.run(first)
    assert record is not None and record.summary == {"env_steps": 20, "success_rate": 0.5}
    assert record.config["seed"] == 3 and record.host == "host-a"
    now = time.time()
    store.heartbeat(first, "driver", now - 50)  # older than lost_after_seconds: the driver went away
    store.heartbeat(second, "driver", now - 1)
    store.heartbeat(second, "rollout-0", now)
    assert set(store.heartbeats(second)) == {"driver", "rollout-0"}
    assert store.effective_status(store.run(first), now)[0] is RunStatus.LOST
    status, age = store.effective_status(store.run(second), now)
    assert status is RunStatus.RUNNING and age == pytest.approx(0.0, abs=1e-3)
    store.update_run(first, status=RunStatus.FINISHED, stopped_at=now)
    finished = store.run(first)
    assert finished.status is RunStatus.FINISHED and finished.stopped_at == pytest.approx(now)
    assert store.effective_status(finished, now)[0] is RunStatus.FINISHED  # ended runs are never lost
    assert store.run("test-no-such-run") is None


def test_policy_versions_and_notification(store: RunStore, monkeypatch: pytest.MonkeyPatch) -> None:
    run_id = _new_run(store, "policy")
    assert store.policy_version(run_id) == -1 and store.latest_policy(run_id) is None
    store.publish_policy(run_id, 3, b"weights-3", 1.0)
    store.publish_policy(run_id, 2, b"stale", 2.0)  # an older version never replaces a newer one
    policy = store.latest_policy(run_id)
    assert policy is not None and (policy.version, policy.data) == (3, b"weights-3")
    assert store.wait_for_policy(run_id, 3, timeout=0.2) is None

    following = threading.Event()  # set as follow_policy starts its first wait: the publication comes during it
    wait_for_policy = store.wait_for_policy

    def wait_and_tell(*args: object, **kwargs: object) -> object:
        following.set()
        return wait_for_policy(*args, **kwargs)

    monkeypatch.setattr(store, "wait_for_policy", wait_and_tell)

    def publish_while_followed() -> None:
        wait_until(following.is_set, 10.0, what="follow_policy's first wait")
        store.publish_policy(run_id, 7, b"\x00weights-7\xff", 3.0)

    threading.Thread(target=publish_while_followed).start()
    started = time.monotonic()
    seen = list(store.follow_policy(run_id, after_version=3, poll_seconds=1.0, until=time.time() + 3.0))
    assert [(p.version, p.data) for p in seen] == [(7, b"\x00weights-7\xff")]
    assert time.monotonic() - started >= 2.7  # followed until the deadline, one new version seen


def test_evals_and_progress_in_order_and_trimmed(store: RunStore) -> None:
    run_id = _new_run(store, "records")
    for u in range(1, 13):
        store.add_progress(run_id, {"updates": u, "success_rate": u / 12}, keep=5)
    kept = [r["updates"] for r in store.progress(run_id)]
    assert kept[-5:] == [8, 9, 10, 11, 12] and kept == sorted(kept) and len(kept) <= 10
    store.add_eval(run_id, {"env_steps": 100, "success_rate": 0.25})
    store.add_eval(run_id, {"env_steps": 200, "success_rate": 0.5})
    store.add_eval(run_id, {"env_steps": 200, "success_rate": 0.75})  # the final evaluation at the same step
    assert [e["success_rate"] for e in store.evals(run_id)] == [0.25, 0.5, 0.75]


def test_a_resumed_run_drops_what_was_logged_past_its_checkpoint(store: RunStore) -> None:
    """A driver crashed after update 8 and the run resumes from its checkpoint at update 5: the records of
    updates 6..8 (and an evaluation past the checkpoint's env steps) of the crashed driver go, none repeats."""
    run_id = _new_run(store, "resume")
    for u in range(1, 9):
        store.add_progress(run_id, {"updates": u, "run": "crashed"}, keep=100)
    store.add_eval(run_id, {"env_steps": 500, "success_rate": 0.25})
    store.add_eval(run_id, {"env_steps": 800, "success_rate": 0.5})
    # the resumed driver is a new process: for the local store, a new store object on the same files
    resumed = LocalRunStore(store.root) if isinstance(store, LocalRunStore) else store
    for u in range(6, 11):
        resumed.add_progress(run_id, {"updates": u, "run": "resumed"}, keep=100)
    resumed.add_eval(run_id, {"env_steps": 600, "success_rate": 0.75})
    records = [(r["updates"], r["run"]) for r in store.progress(run_id)]
    assert records == [(u, "crashed") for u in range(1, 6)] + [(u, "resumed") for u in range(6, 11)]
    assert [e["env_steps"] for e in store.evals(run_id)] == [500, 600]


def test_store_specs() -> None:
    for good in (None, "redis://127.0.0.1:6379/3", "rediss://:secret@redis.example:6380/0?ssl_ca_certs=/ca.pem",
                 "runs", "file:/tmp/runs"):
        check_spec(good)
    for bad, why in (("redis://:6379/0", "needs a host"), ("redis://h:port/0", "port"), ("redis://h:1/x", "database"),
                     ("http://h/", "expected redis://")):
        with pytest.raises(StoreSpecError, match=why):
            check_spec(bad)
    assert isinstance(open_store(None, Path("somewhere")), LocalRunStore)


def test_redis_password_is_never_shown(redis_run_ids: list[str]) -> None:
    from runstore.redis_store import RedisRunStore, redacted

    assert redacted("redis://:hunter2@127.0.0.1:6379/4") == "redis://:***@127.0.0.1:6379/4"
    assert redacted("rediss://user:pw@h/0") == "rediss://user:***@h/0"
    store = RedisRunStore(f"redis://:hunter2@127.0.0.1:6379/{redis_url().rsplit('/', 1)[1]}")
    assert "hunter2" not in store.description


def test_buffered_writes_survive_an_outage(redis_run_ids: list[str]) -> None:
    """Redis goes away (a relay cut) while a run writes: writes are held with one warning, retried with
    backoff, and all arrive once it is back; what was stored before is intact."""
    from runstore.redis_store import RedisRunStore

    proxy = TcpProxy()
    warnings: list[str] = []
    config = RunStoreConfig(reconnect_min_seconds=0.05, reconnect_max_seconds=0.4)
    buffered = BufferedRunStore(RedisRunStore(redis_url(proxy.port), socket_timeout=1.0), config, warnings.append)
    run_id = _new_run(buffered, "outage")
    redis_run_ids.append(run_id)
    for u in range(1, 4):
        buffered.add_progress(run_id, {"updates": u}, keep=100)
    assert buffered.flush(5.0)
    proxy.down()
    for u in range(4, 30):
        buffered.add_progress(run_id, {"updates": u}, keep=100)
        buffered.heartbeat(run_id, "driver", time.time())  # merged while held: one write, not 26
        buffered.publish_policy(run_id, u, f"w{u}".encode(), time.time())
    deadline = time.monotonic() + 10
    while buffered.stats.available and time.monotonic() < deadline:  # the writer notices the outage
        time.sleep(0.05)
    stats = buffered.stats
    assert not stats.available and stats.outages == 1 and stats.pending == 26 + 2
    assert len(warnings) == 1 and "unavailable" in warnings[0]
    direct = RedisRunStore(redis_url())
    assert [r["updates"] for r in direct.progress(run_id)] == [1, 2, 3]  # stored before the outage: intact
    proxy.up()
    assert buffered.flush(10.0), buffered.stats
    assert [r["updates"] for r in direct.progress(run_id)] == list(range(1, 30))
    assert direct.policy_version(run_id) == 29 and direct.latest_policy(run_id).data == b"w29"
    assert buffered.stats.available and "is back" in warnings[-1]
    buffered.close()
    direct.close()
    proxy.down()


def test_eval_follows_published_versions(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                        monkeypatch: pytest.MonkeyPatch) -> None:
    """``sosmarl eval --follow``: one evaluation per new version, until the run ends."""
    import json

    from sosmarl.commands import eval_follow

    monkeypatch.setattr(eval_follow, "WAIT_SECONDS", 0.5)
    import actors.evaluation

    evaluations: list[object] = []  # one entry per finished evaluation (one per version followed)
    real_evaluate = actors.evaluation.evaluate_policy

    def evaluate_and_tell(*args: object, **kwargs: object) -> object:
        result = real_evaluate(*args, **kwargs)
        evaluations.append(result)
        return result

    monkeypatch.setattr(actors.evaluation, "evaluate_policy", evaluate_and_tell)

    weights = (Path(__file__).resolve().parents[2] / "policies" / "arena-1b2a-10.safetensors").read_bytes()
    store = LocalRunStore(tmp_path)
    store.put_run(RunRecord("followed", RunStatus.RUNNING, time.time(), "h", str(tmp_path / "followed"),
                            {"scenario": "arena-1b2a-10", "map_seed": 0}))
    store.heartbeat("followed", "driver", time.time())
    store.publish_policy("followed", 4, weights, time.time())

    def train_on() -> None:
        # version 4 is evaluated first (a newer one would be taken instead: newest wins), then version 9, and only
        # then does the run end: eval --follow must not see the end before the last version's evaluation
        wait_until(lambda: len(evaluations) >= 1, 120, what="the evaluation of version 4")
        store.publish_policy("followed", 9, weights, time.time())
        wait_until(lambda: len(evaluations) >= 2, 120, what="the evaluation of version 9")
        store.update_run("followed", status=RunStatus.FINISHED, stopped_at=time.time())

    threading.Thread(target=train_on).start()
    code = main(["eval", "--follow", "followed", "--run-store", str(tmp_path), "--scenario", "arena-1b2a-10",
                 "--episodes", "3", "--json"])
    assert code == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [r["version"] for r in lines] == [4, 9] and all(r["success_rate"] == 1.0 for r in lines)
    assert main(["eval", "--scenario", "arena-1b2a-10"]) == 2  # neither --checkpoint nor --follow


def test_close_while_the_store_is_still_away_is_bounded(redis_run_ids: list[str]) -> None:
    from runstore.redis_store import RedisRunStore

    proxy = TcpProxy()
    proxy.down()
    warnings: list[str] = []
    config = RunStoreConfig(reconnect_min_seconds=0.05, reconnect_max_seconds=0.2, final_flush_seconds=0.5)
    buffered = BufferedRunStore(RedisRunStore(redis_url(proxy.port), socket_timeout=0.5), config, warnings.append)
    buffered.heartbeat("test-never-sent", "driver", time.time())
    started = time.monotonic()
    buffered.close()
    assert time.monotonic() - started < 5.0
    assert "unavailable" in warnings[0] and "1 writes could not be sent" in warnings[-1], warnings


def test_sosmarl_runs_lists_a_finished_and_a_lost_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    store = LocalRunStore(tmp_path)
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


@pytest.mark.parametrize(("argv", "message"), [
    (["train", "--scenario", "close-1b2a-10", "--run-store", "http://127.0.0.1/"], "expected redis://"),
    (["train", "--scenario", "close-1b2a-10", "--run-store", "redis://127.0.0.1:6379/zero"], "database must be a number"),
    (["train", "--scenario", "close-1b2a-10", "--dashboard", "70000"], "expected a port number"),
    (["dashboard", "--port", "0"], "expected a port number"),
    (["runs", "--run-store", "redis://h:port/0"], "port is not a number"),
])
def test_store_and_dashboard_flags_are_checked_first(argv: list[str], message: str, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    """A wrong --run-store or dashboard port is one line and exit status 2, before a run or server starts."""
    if argv[0] == "train":
        argv = [*argv, "--run-dir", str(tmp_path / "run")]
    assert main(argv) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    errors = [line for line in lines if line.startswith("error: ")]
    assert len(errors) == 1 and message in errors[0] and errors[0] == lines[-1], lines
    assert not (tmp_path / "run").exists()  # nothing was created
