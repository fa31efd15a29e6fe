"""The capacity watch on a hand-driven clock: who waits is named once, and a run that waited too long ends."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

from actors.capacity import CapacityWatch
from actors.driver import LoopOutputs, StartingPoint, TrainingLoop
from actors.messages import RolloutInfo, RunCounters
from actors.metrics import RunMetrics
from actors.run_config import load_run_config
from actors.run_dir import RunDirectory
from runstore.recorder import NullRecorder
from tests.actors.test_driver import FakeLinks, _episodes


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def _watch(wait: float = 300.0, notice: float = 60.0) -> tuple[CapacityWatch, Clock, list[str]]:
    clock, lines = Clock(), []
    return CapacityWatch(wait, clock, "0.5 CPU free and the resource 'rollout'", warn=lines.append, notice_seconds=notice), clock, lines


def test_a_waiting_worker_is_named_once_per_batch_after_the_notice_time() -> None:
    watch, clock, lines = _watch()
    watch.launched(0)
    watch.launched(1)
    clock.now += 59.0
    assert not watch.check(learner_idle=True) and lines == []
    clock.now += 1.0
    watch.check(learner_idle=True)
    watch.check(learner_idle=True)
    assert len(lines) == 2 and "rollout worker 0 has returned no batch for 60 s" in lines[0]
    assert "0.5 CPU free and the resource 'rollout'" in lines[0] and "cluster.capacity_wait_seconds=300" in lines[0]
    watch.returned(0)
    watch.launched(0)  # its next batch is on time: nothing more is said about it
    clock.now += 30.0
    watch.check(learner_idle=True)
    assert len(lines) == 2


def test_the_run_ends_only_after_the_wait_with_the_learner_idle_and_no_batch_back() -> None:
    watch, clock, lines = _watch(wait=300.0)
    watch.launched(0)
    clock.now += 299.0
    assert not watch.check(learner_idle=True)
    clock.now += 1.0
    assert not watch.check(learner_idle=False)  # the learner still has a batch: not yet
    assert watch.check(learner_idle=True) and watch.exhausted
    assert lines[-1].startswith("error: no rollout worker returned a batch for 300 s")
    assert watch.check(learner_idle=True) and sum(line.startswith("error") for line in lines) == 1


def test_a_batch_back_restarts_the_wait() -> None:
    watch, clock, _ = _watch(wait=300.0)
    watch.launched(0)
    watch.launched(1)
    clock.now += 250.0
    watch.returned(1)  # one worker still delivers: the run is not out of capacity
    watch.launched(1)
    clock.now += 250.0
    assert not watch.check(learner_idle=True)


def test_the_notice_never_comes_after_the_end() -> None:
    watch, _, _ = _watch(wait=20.0, notice=60.0)
    assert watch.notice_seconds == 20.0


def test_a_loop_whose_workers_never_return_ends_and_skips_the_final_evaluation(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config = load_run_config(None, ["rollout.num_workers=2", "cluster.capacity_wait_seconds=120",
                                    "placement.rollout=rollout"])
    run_dir = RunDirectory(tmp_path / "run")
    run_dir.create(config)
    links, clock = FakeLinks(), Clock()
    loop = TrainingLoop(config, links, LoopOutputs(run_dir, RunMetrics(), NullRecorder()), None,
                        StartingPoint(RunCounters(), 0, "w0"), clock=clock)
    for i in (0, 1):
        loop.launch(i)
    info_ref = next(iter(loop.rollouts))
    loop.rollouts.pop(info_ref)
    loop.on_rollout_done("b1", RolloutInfo(0, 0, 32, _episodes([])))  # one batch back, then nothing
    loop.start_next_update()
    clock.now += 200.0
    loop.step(timeout=0.0)
    assert not loop.done(threading.Event())  # an update is in flight: the learner is not idle
    loop.update = None
    loop.step(timeout=0.0)
    assert loop.done(threading.Event())
    err = capsys.readouterr().err
    assert "rollout worker 1 has returned no batch for 200 s" in err and "0.5 CPU free and the resource 'rollout'" in err
    assert "error: no rollout worker returned a batch for 200 s" in err
