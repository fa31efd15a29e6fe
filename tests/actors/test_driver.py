"""The driver's handlers on plain objects: a fake port to the actors, no Ray cluster."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from ray.exceptions import ActorDiedError

from actors.checkpoints import CheckpointSchedule
from actors.driver import LearnerDiedError, LoopOutputs, StartingPoint, TrainingLoop
from actors.evaluation import EvalResult
from actors.messages import RolloutInfo, RunCounters, UpdateReport
from actors.metrics import RunMetrics
from actors.run_config import load_run_config
from actors.run_dir import RunDirectory
from learner.batch import EpisodeStats
from learner.config import ModelConfig
from learner.policy import Policy
from learner.weights_io import load_weights, policy_bytes
from runstore.recorder import NullRecorder

MODEL = ModelConfig(embed_dim=16, num_heads=2, env_cnn_channels=(4, 8), box_cnn_channels=(4, 8), mixer_hidden=8,
                    state_dim=16, scoring_hidden=8)


class FakeLinks:
    """Records what the loop asks of the actors; refs are plain strings."""

    def __init__(self) -> None:
        self.launched: list[int] = []
        self.replaced: list[int] = []
        self.published: list[tuple[int, Any]] = []
        self.saved: list[tuple[Path, RunCounters]] = []
        self.evals: list[tuple[Any, int]] = []
        self.labels: list[Any] = []
        self.updates: list[Any] = []
        self.store_gone = False
        self.store_held = 0  # the version the store holds when the loop starts (connect published it)
        self.restarts_left = 3
        self.unreachable_only = False
        self._n = 0

    def _ref(self, kind: str) -> str:
        self._n += 1
        return f"{kind}{self._n}"

    def launch_rollout(self, worker_id: int) -> tuple[Any, Any]:
        self.launched.append(worker_id)
        return self._ref("batch"), self._ref("info")

    def replace_rollout(self, worker_id: int) -> None:
        self.replaced.append(worker_id)

    def submit_update(self, batch_ref: Any) -> tuple[Any, Any]:
        self.updates.append(batch_ref)
        return self._ref("report"), self._ref("weights")

    def publish(self, version: int, weights_ref: Any) -> int:
        if self.store_gone:
            raise ActorDiedError()
        held = self.published[-1][0] if self.published else self.store_held
        self.published.append((version, weights_ref))
        return held

    def add_labels(self, labels: list[Any]) -> None:
        self.labels.extend(labels)

    def eval_weights(self, newest_ref: Any) -> Any:
        return newest_ref

    def start_eval(self, weights_ref: Any, seed: int) -> Any:
        self.evals.append((weights_ref, seed))
        return self._ref("eval")

    def save(self, path: Path, counters: RunCounters) -> Any:
        path.write_bytes(b"checkpoint")
        self.saved.append((path, counters))
        return self._ref("save")

    def restarted_learner(self, after_version: int) -> tuple[RunCounters, int, Any] | None:
        if self.restarts_left == 0:
            raise ActorDiedError()  # Ray restarts no more
        self.restarts_left -= 1
        if self.unreachable_only:
            return None
        return RunCounters(env_steps=64, agent_steps=128, updates=2, episodes=3), after_version + 1, "restored"

    def final_weights(self) -> tuple[int, bytes]:
        raise AssertionError("the handlers under test never ask for the final weights")

    def put(self, value: Any) -> Any:
        return value

    def get(self, ref: Any) -> Any:
        return None

    def wait(self, refs: list[Any], timeout: float) -> list[Any]:
        return []


def _episodes(successes: list[bool]) -> EpisodeStats:
    k = len(successes)
    return EpisodeStats(np.ones(k, np.float32), np.array(successes, bool), np.ones(k, np.float32), np.ones(k, np.int32))


def _loop(tmp_path: Path, *overrides: str) -> tuple[TrainingLoop, FakeLinks]:
    config = load_run_config(None, ["rollout.num_workers=2", "rollout.max_queued_batches=2",
                                    "limits.checkpoint_every=2", "limits.eval_every=3", "limits.keep_checkpoints=2",
                                    *overrides])
    run_dir = RunDirectory(tmp_path / "run")
    run_dir.create(config)
    links = FakeLinks()
    loop = TrainingLoop(config, links, LoopOutputs(run_dir, RunMetrics(), NullRecorder()), None,
                        StartingPoint(RunCounters(), 0, "w0"))
    return loop, links


def _report(version: int, dropped: bool = False) -> UpdateReport:
    return UpdateReport(version, 0, dropped, 0.01, 32, 64, {"td": 1.0}, 5)


def test_a_finished_rollout_queues_its_batch_and_relaunches_the_worker(tmp_path: Path) -> None:
    loop, links = _loop(tmp_path)
    loop.on_rollout_done("b1", RolloutInfo(0, 0, 32, _episodes([True, False])))
    assert list(loop.queue) == ["b1"] and links.launched == [0]
    assert loop.progress.episodes == 2 and loop.recent.means()[0] == 0.5
    loop.start_next_update()
    assert links.updates == ["b1"] and loop.update is not None and not loop.queue


def test_flow_control_parks_a_worker_while_the_queue_is_full(tmp_path: Path) -> None:
    loop, links = _loop(tmp_path)
    loop.on_rollout_done("b1", RolloutInfo(0, 0, 32, _episodes([]), curriculum_radius=4))
    loop.on_rollout_done("b2", RolloutInfo(1, 0, 32, _episodes([]), curriculum_radius=2))
    assert loop.progress.curriculum_radius == 2  # the worker farthest behind
    assert list(loop.parked) == [1] and links.launched == [0]
    loop.start_next_update()  # the learner takes a batch: the parked worker goes on
    assert links.launched == [0, 1] and not loop.parked


def test_without_flow_control_the_oldest_batch_is_dropped(tmp_path: Path) -> None:
    loop, _ = _loop(tmp_path, "rollout.flow_control=false")
    for i, ref in enumerate(("b1", "b2", "b3")):
        loop.on_rollout_done(ref, RolloutInfo(i % 2, 0, 32, _episodes([])))
    assert list(loop.queue) == ["b2", "b3"] and loop.progress.dropped_batches == 1


def test_a_lost_rollout_worker_is_replaced_and_relaunched(tmp_path: Path) -> None:
    loop, links = _loop(tmp_path)
    loop.on_rollout_lost(1)
    assert links.replaced == [1] and links.launched == [1] and loop.progress.worker_restarts == 1


def test_updates_publish_count_checkpoint_and_evaluate_when_due(tmp_path: Path) -> None:
    loop, links = _loop(tmp_path)
    for version in (1, 2, 3):
        loop.on_update_done(_report(version), f"w{version}")
    p = loop.progress
    assert [v for v, _ in links.published] == [1, 2, 3] and p.updates == 3 and p.env_steps == 96
    assert p.agent_steps == 192 and p.label_replay == 5 and p.policy_version == 3
    assert [path.name for path, _ in links.saved] == ["ckpt_000000002.pt"]  # checkpoint_every=2
    assert links.saved[0][1].updates == 2
    assert links.evals == [("w3", links.evals[0][1])]  # eval_every=3, on the newest weights
    assert len(loop.run_dir.read_jsonl("metrics.jsonl")) == 3


def test_a_dropped_update_counts_as_dropped_and_publishes_nothing(tmp_path: Path) -> None:
    loop, links = _loop(tmp_path)
    loop.on_update_done(_report(0, dropped=True), None)
    assert not links.published and loop.progress.updates == 0 and loop.progress.dropped_batches == 1
    # no progress record of its own: metrics.jsonl holds one record per update number
    assert loop.run_dir.read_jsonl("metrics.jsonl") == []
    loop.on_update_done(_report(1), "w1")
    (record,) = loop.run_dir.read_jsonl("metrics.jsonl")
    assert record["updates"] == 1 and record["dropped_batches"] == 1


def test_an_evaluation_is_logged_and_frees_the_slot(tmp_path: Path) -> None:
    loop, links = _loop(tmp_path)
    weights = {f"w{v}": policy_bytes(Policy(MODEL, seed=v), v) for v in (3, 4, 5)}
    links.get = weights.get  # type: ignore[method-assign]
    loop.evaluation = "eval1"
    loop.on_eval_done(EvalResult(3, 2, 0.5, 0.5, -1.0, 20.0), "w3")
    assert loop.evaluation is None and loop.progress.last_eval is not None
    assert loop.run_dir.read_jsonl("eval.jsonl")[0]["success_rate"] == 0.5
    # the best evaluation keeps its weights: a worse one leaves them, a better one replaces them
    loop.on_eval_done(EvalResult(4, 2, 0.0, 0.0, -1.0, 20.0), "w4")
    assert loop.run_dir.best_record()["policy_version"] == 3
    loop.on_eval_done(EvalResult(5, 2, 1.0, 1.0, 1.0, 20.0), "w5")
    best = loop.run_dir.best_record()
    assert best["policy_version"] == 5 and best["success_rate"] == 1.0
    assert load_weights(Policy(MODEL, seed=0), loop.run_dir.best_policy_path.read_bytes()) == 5
    # a resumed loop starts from the stored best, not below it
    again = TrainingLoop(loop.config, links, LoopOutputs(loop.run_dir, RunMetrics(), NullRecorder()), None,
                         StartingPoint(RunCounters(), 5, "w5"))
    assert again.best_success == 1.0


def test_on_eval_gets_each_evaluation_record_after_it_is_logged(tmp_path: Path) -> None:
    # A sweep's trial reports what on_eval gets to Ray Tune; it must be the record eval.jsonl holds, logged first.
    loop, links = _loop(tmp_path)
    weights = {f"w{v}": policy_bytes(Policy(MODEL, seed=v), v) for v in (3, 4)}
    links.get = weights.get  # type: ignore[method-assign]
    seen: list[tuple[dict[str, Any], int]] = []
    loop.on_eval = lambda record: seen.append((record, len(loop.run_dir.read_jsonl("eval.jsonl"))))
    loop.progress.env_steps = 96
    loop.on_eval_done(EvalResult(3, 2, 0.5, 0.25, -1.0, 20.0), "w3")
    loop.progress.env_steps = 192
    loop.on_eval_done(EvalResult(4, 2, 1.0, 1.0, 1.0, 4.0), "w4")
    assert [(r["env_steps"], r["success_rate"], r["reach_rate"], logged) for r, logged in seen] == [
        (96, 0.5, 0.25, 1), (192, 1.0, 1.0, 2)]
    assert [r for r, _ in seen] == loop.run_dir.read_jsonl("eval.jsonl")


def test_labels_go_to_the_learner(tmp_path: Path) -> None:
    from types import SimpleNamespace

    loop, links = _loop(tmp_path)
    batch = SimpleNamespace(labels_computed=7, compute_seconds=0.01)
    loop.on_labels([batch])  # type: ignore[list-item]
    assert links.labels == [batch]


def test_a_restarted_learner_continues_from_its_checkpoint(tmp_path: Path) -> None:
    loop, links = _loop(tmp_path)
    for version in (1, 2, 3):
        loop.on_update_done(_report(version), f"w{version}")
    loop.on_learner_lost()
    p = loop.progress
    assert p.updates == 2 and p.env_steps == 64 and p.learner_restarts == 1
    assert links.published[-1] == (4, "restored") and p.policy_version == 4  # versions never go back
    assert [r["updates"] for r in loop.run_dir.read_jsonl("metrics.jsonl")] == [1, 2]
    assert loop.checkpoints.pending is None  # the lost learner's save is not waited on


def test_a_learner_that_keeps_dying_ends_the_run(tmp_path: Path) -> None:
    loop, links = _loop(tmp_path)
    links.restarts_left = 1
    loop.on_learner_lost()
    with pytest.raises(LearnerDiedError, match="after 1 restarts"):
        loop.on_learner_lost()


def test_a_learner_that_was_only_unreachable_keeps_its_counters(tmp_path: Path) -> None:
    loop, links = _loop(tmp_path)
    loop.on_update_done(_report(1), "w1")
    links.unreachable_only = True
    loop.on_learner_lost()
    assert loop.progress.updates == 1 and loop.progress.learner_restarts == 0 and loop.update is None


def test_a_store_that_is_gone_ends_the_loop(tmp_path: Path) -> None:
    loop, links = _loop(tmp_path)
    links.store_gone = True
    loop.on_update_done(_report(1), "w1")
    assert loop.store_lost and loop.done(threading.Event()) and loop.progress.updates == 1


def test_a_restarted_store_is_refilled_by_the_next_publish_and_counted(tmp_path: Path) -> None:
    loop, links = _loop(tmp_path)
    loop.on_update_done(_report(1), "w1")
    links.published.clear()
    links.store_held = -1  # Ray restarted it: it lost what it held
    loop.on_update_done(_report(2), "w2")
    assert links.published == [(2, "w2")] and loop.progress.store_restarts == 1 and not loop.store_lost


def test_checkpoints_are_named_by_update_and_pruned_when_complete(tmp_path: Path) -> None:
    waited: list[Any] = []
    schedule = CheckpointSchedule(tmp_path, every=5, keep=2, wait=waited.append)

    def save(path: Path) -> Any:
        path.write_bytes(b"x")
        return path.name

    assert schedule.due(10) and not schedule.due(11)
    for updates in (5, 10, 15):
        schedule.start(updates, save)
    assert schedule.pending == "ckpt_000000015.pt" and waited == ["ckpt_000000005.pt", "ckpt_000000010.pt"]
    assert schedule.write_now(20, save).name == "ckpt_000000020.pt"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt_000000015.pt", "ckpt_000000020.pt"]


def test_a_probe_actor_the_pool_replaced_is_counted_as_a_restart(tmp_path: Path) -> None:
    from types import SimpleNamespace

    from actors.probe_pool import PoolStats

    def stats(restarts: int, lost: int) -> PoolStats:
        return PoolStats(submitted=4, dropped=0, completed=2, lost=lost, restarts=restarts, queued=0, in_flight=1,
                         labels=10, label_lag_mean=0.1, label_lag_max=0.2)

    loop, _ = _loop(tmp_path)
    pool = SimpleNamespace(stats=stats(0, 0), poll=lambda: [])
    loop.pool = pool  # type: ignore[assignment]
    loop.poll_probes()
    pool.stats = stats(1, 1)  # the pool rebuilt a dead actor; one request was lost with it
    loop.poll_probes()
    loop.poll_probes()  # counted once, not at every poll
    prom = loop.metrics.exposition().decode()
    assert loop.progress.probe_restarts == 1
    assert 'sosmarl_worker_restarts_total{role="probe"} 1.0' in prom
    assert 'sosmarl_probe_requests_total{outcome="lost"} 1.0' in prom


def test_the_time_breakdown_adds_up_per_process_and_phase_and_is_exported(tmp_path: Path) -> None:
    loop, _ = _loop(tmp_path)
    loop.on_rollout_done("b1", RolloutInfo(0, 0, 32, _episodes([]), phases={"env": 0.5, "inference": 1.0}))
    loop.on_rollout_done("b2", RolloutInfo(1, 0, 32, _episodes([]), phases={"env": 0.25, "idle": 0.125}))
    loop.on_update_done(UpdateReport(1, 0, False, 0.5, 32, 64, {}, 0, phases={"epochs": 0.375, "idle": 2.0}), "w1")
    loop.on_update_done(UpdateReport(2, 0, True, 0.0, 32, 64, {}, 0, phases={"idle": 1.0}), "w2")  # dropped: still time
    assert loop.progress.time_breakdown == {"rollout": {"env": 0.75, "inference": 1.0, "idle": 0.125},
                                            "learner": {"epochs": 0.375, "idle": 3.0}}
    prom = loop.metrics.exposition().decode()
    assert 'sosmarl_time_seconds_total{phase="env",process="rollout"} 0.75' in prom
    assert 'sosmarl_time_seconds_total{phase="idle",process="learner"} 3.0' in prom


def test_a_synchronous_worker_waits_for_the_weights_its_batch_made(tmp_path: Path) -> None:
    loop, links = _loop(tmp_path, "rollout.synchronous=true", "rollout.num_workers=1")
    loop.on_rollout_done("b1", RolloutInfo(0, 0, 32, _episodes([])))
    assert list(loop.parked) == [0] and links.launched == []
    loop.start_next_update()  # the learner takes the batch: the worker still waits
    assert links.updates == ["b1"] and links.launched == []
    loop.on_update_done(_report(1), "w1")
    assert [v for v, _ in links.published] == [1] and links.launched == [0] and not loop.parked


def test_the_curriculum_radius_is_the_farthest_behind_and_minus_one_once_every_worker_is_done(tmp_path: Path) -> None:
    loop, _ = _loop(tmp_path, "rollout.flow_control=false")
    loop.on_rollout_done("b1", RolloutInfo(0, 0, 32, _episodes([]), curriculum_radius=-1))
    loop.on_rollout_done("b2", RolloutInfo(1, 0, 32, _episodes([]), curriculum_radius=3))
    assert loop.progress.curriculum_radius == 3
    loop.on_rollout_done("b3", RolloutInfo(1, 0, 32, _episodes([]), curriculum_radius=-1))
    assert loop.progress.curriculum_radius == -1 and loop.progress.as_dict()["curriculum_radius"] == -1


def test_an_update_whose_batch_died_with_its_node_is_a_dropped_batch_and_the_run_goes_on(tmp_path: Path) -> None:
    from ray.exceptions import ObjectLostError, ObjectReconstructionFailedError

    loop, links = _loop(tmp_path)

    class LostBatch(FakeLinks):
        def get(self, ref: Any) -> Any:
            raise ObjectReconstructionFailedError("0" * 56)

    loop.links = LostBatch()
    loop.queue.append("b1")
    loop.start_next_update()
    loop.dispatch(loop.update[0])
    assert loop.update is None and loop.progress.dropped_batches == 1 and loop.progress.updates == 0
    assert issubclass(ObjectReconstructionFailedError, ObjectLostError)
