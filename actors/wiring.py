"""The one wiring function of a training run: it connects the parts, and the event loop runs them.

    rollout actors --batch refs--> bounded queue --> learner actor --weights ref--> weight store
          ^                                                                              |
          +---------------------------- pull newest version ----------------------------+
    rollout actors --probe requests--> probe pool --label batches--> learner (scoring replay)

The driver never touches trajectory data: it moves object references. Every
queue is bounded (one rollout in flight per worker, ``max_queued_batches``
batches waiting, one update in flight, the probe pool's own bounds), so the
object store holds a constant number of batches and weight copies however
long the run. :func:`connect` builds the actors and :class:`RayLinks`, the
port through which :class:`actors.driver.TrainingLoop` reaches them; the
handlers and the faults they survive are in ``actors/driver.py``.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import ray
from ray.exceptions import ActorUnavailableError

from actors.driver import (CapacityLostError, LearnerDiedError, LoopOutputs, StartingPoint, TrainingLoop,
                           WeightStoreLostError)
from actors.evaluation import evaluate_weights
from actors.messages import RunCounters
from actors.metrics import RunMetrics
from actors.probe_pool import ProbePool
from actors.progress import Progress
from actors.ray_actors import LearnerDeviceError, learner_actor, probe_actor, rollout_actor, weight_store_actor
from actors.run_config import RunConfig, run_config_dict
from actors.run_dir import RunDirectory
from actors.tensorboard_log import TensorBoardLog
from env_server.scenarios import Scenario, apply_overrides, get_scenario
from common.seeds import Stream, stream_seed
from learner.checkpoint import CHECKPOINT_PATTERN
from learner.label_batch import LabelBatch
from runstore.base import RunStatus
from runstore.recorder import NullRecorder, RunRecorder

__all__ = ["ActorNames", "CapacityLostError", "LearnerDeviceError", "LearnerDiedError", "Progress", "RayLinks", "WeightStoreLostError",
           "connect", "resolve_scenario", "run_training"]


@dataclass(frozen=True)
class ActorNames:
    """Ray names of a run's actors (unique per run directory), so tools and tests can find them."""

    run: str
    """The run's name (its directory's name)."""

    @property
    def learner(self) -> str:
        return f"{self.run}:learner"

    @property
    def store(self) -> str:
        return f"{self.run}:weights"

    def rollout(self, i: int, generation: int = 0) -> str:
        return f"{self.run}:rollout:{i}" + (f"#{generation}" if generation else "")

    def probe(self, i: int) -> str:
        return f"{self.run}:probe:{i}"


def resolve_scenario(config: RunConfig) -> Scenario:
    return apply_overrides(get_scenario(config.scenario), config.scenario_set)


def resumed_rollout_config(config: RunConfig, run_dir: RunDirectory, resume_from: Path | None) -> RunConfig:
    """The config the rollout workers of a run resumed from ``resume_from`` start with: their start curriculum
    where the run's log says it stood at that checkpoint (``explore.start_radius``; the full radius once it had
    ended), not at radius 0 again (a shift of the start distribution that set off a collapse: docs/LEARNING.md).
    ``config`` itself when the run is not resumed or logged no radius."""
    if resume_from is None:
        return config
    match = CHECKPOINT_PATTERN.match(Path(resume_from).name)
    radius = run_dir.curriculum_radius_at(int(match.group(1))) if match else None
    if radius is None:
        return config
    ended = radius < 0  # -1: the starts were the scenario's own (StartCurriculum caps it at the full radius)
    explore = config.explore.model_copy(update={"start_radius": 2**31 - 1 if ended else radius})
    return config.model_copy(update={"explore": explore})


class RayLinks:
    """The actors of one run, as :class:`actors.loop_ports.Links` (the only place the loop meets Ray)."""

    def __init__(self, config: RunConfig, scenario: Scenario, names: ActorNames, checkpoint_dir: Path,
                 resume_from: Path | None, rollout_config: RunConfig | None = None) -> None:
        self.config, self.scenario, self.names = config, scenario, names
        self.rollout_config = config if rollout_config is None else rollout_config  # what workers start with
        self.store = weight_store_actor(config).options(name=names.store).remote()
        self.learner = learner_actor(config).options(name=names.learner).remote(
            config, None if resume_from is None else str(resume_from), str(checkpoint_dir))
        self._rollout_cls = rollout_actor(config)
        self._generation: dict[int, int] = {}
        self.workers = {i: self._new_worker(i) for i in range(config.rollout.num_workers)}
        self._eval_task = ray.remote(num_cpus=0, resources=config.placement.request("evaluation"))(evaluate_weights)

    def _new_worker(self, i: int) -> Any:
        # A replacement gets a fresh name: the dead actor's name may not be released yet.
        self._generation[i] = self._generation.get(i, -1) + 1
        name = self.names.rollout(i, self._generation[i])
        return self._rollout_cls.options(name=name).remote(i, self.scenario, self.rollout_config, self.store)

    def start(self) -> tuple[RunCounters, int, Any]:
        """The learner's starting counters and version, its weights published: (counters, version, weights ref).

        Raises LearnerDeviceError (one line, a user error) when the learner's GPU is of no use to torch there.
        """
        self._check_learner_device()
        counters = ray.get(self.learner.counters_at_start.remote())
        self._incarnation = ray.get(self.learner.incarnation.remote())
        version, weights = ray.get(self.learner.weights.remote())
        ref = ray.put(weights)
        self.publish(version, ref)
        return counters, version, ref

    def launch_rollout(self, worker_id: int) -> tuple[Any, Any]:
        return self.workers[worker_id].rollout_with_info.options(num_returns=2).remote()

    def replace_rollout(self, worker_id: int) -> None:
        self.workers[worker_id] = self._new_worker(worker_id)

    def submit_update(self, batch_ref: Any) -> tuple[Any, Any]:
        return self.learner.update.options(num_returns=2).remote(batch_ref)

    def publish(self, version: int, weights_ref: Any) -> int:
        return ray.get(self.store.publish.remote(version, [weights_ref]))

    def add_labels(self, labels: list[LabelBatch]) -> None:
        self.learner.add_labels.remote(labels)

    def eval_weights(self, newest_ref: Any) -> Any:
        return newest_ref if self.config.learner.ema_decay == 0 else self.learner.eval_weights.remote()

    def start_eval(self, weights_ref: Any, seed: int) -> Any:
        return self._eval_task.remote(weights_ref, self.scenario, self.config.map_seed,
                                      self.config.limits.eval_episodes, seed)

    def save(self, path: Path, counters: RunCounters) -> Any:
        return self.learner.save.remote(str(path), counters)

    def _check_learner_device(self) -> None:
        problem = ray.get(self.learner.device_problem.remote())
        if problem is not None:
            raise LearnerDeviceError(problem)

    def restarted_learner(self, after_version: int) -> tuple[RunCounters, int, Any] | None:
        incarnation = _when_available(self.learner.incarnation, self.config.cluster.learner_restart_wait_seconds)
        if incarnation == self._incarnation:  # unreachable for a while, not restarted: its state is intact
            return None
        self._incarnation = incarnation
        self._check_learner_device()  # restarted on another node, whose torch may not use its GPU
        counters = ray.get(self.learner.counters_at_start.remote())
        ray.get(self.learner.continue_versions_after.remote(after_version))
        version, weights = ray.get(self.learner.weights.remote())
        return counters, version, ray.put(weights)

    def final_weights(self) -> tuple[int, bytes]:
        return ray.get(self.learner.final_weights.remote())

    def put(self, value: Any) -> Any:
        return ray.put(value)

    def get(self, ref: Any) -> Any:
        return ray.get(ref)

    def wait(self, refs: list[Any], timeout: float) -> list[Any]:
        return ray.wait(refs, num_returns=1, timeout=timeout)[0] if refs else []

    def close(self) -> None:
        for handle in (*self.workers.values(), self.learner, self.store):
            ray.kill(handle)


def _when_available(method: Any, wait: float) -> Any:
    """Call an actor method, waiting up to ``wait`` seconds while the actor restarts
    (``cluster.learner_restart_wait_seconds`` for the learner).

    A call to a restarting actor without task retries fails at once with ActorUnavailableError ("the actor
    is restarting"); ActorDiedError (no restarts left) and the wait running out propagate.
    """
    deadline = time.monotonic() + wait
    while True:
        try:
            return ray.get(method.remote())
        except ActorUnavailableError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)


def probe_pool(config: RunConfig, scenario: Scenario, names: ActorNames) -> ProbePool | None:
    """The run's probe pool (None without probe workers)."""
    if not config.probe.num_workers:
        return None
    probe_cls = probe_actor(config)
    return ProbePool(
        lambda slot: probe_cls.options(name=f"{names.probe(slot)}@{time.monotonic_ns()}").remote(
            scenario, config.probe, layout_seed=config.map_seed, obs_boxes=config.model.obs_boxes,
            far_boxes=config.model.far_boxes,
            seed=stream_seed(config.seed, Stream.PROBE, slot),
        ),
        config.probe,
    )


def open_board(config: RunConfig, run_dir: RunDirectory, resumed_env_steps: int | None) -> TensorBoardLog | None:
    """The run's TensorBoard log (None when ``limits.tensorboard`` is off); a fresh run's gets the config."""
    if not config.limits.tensorboard:
        return None
    board = TensorBoardLog(run_dir.tensorboard, resumed_env_steps)
    if resumed_env_steps is None:
        board.config(run_config_dict(config))
    return board


def connect(config: RunConfig, run_dir: RunDirectory, resume_from: Path | None, recorder: RunRecorder,
            on_progress: Callable[[Progress], None] | None,
            on_eval: Callable[[dict[str, Any]], None] | None = None) -> tuple[TrainingLoop, RayLinks, ProbePool | None]:
    """Build the actors and the loop over them (Ray must be initialised)."""
    metrics = RunMetrics()
    if config.cluster.metrics_port:
        metrics.serve(config.cluster.metrics_port)
    scenario, names = resolve_scenario(config), ActorNames(run_dir.root.name)
    links = RayLinks(config, scenario, names, run_dir.checkpoints, resume_from,
                     rollout_config=resumed_rollout_config(config, run_dir, resume_from))
    try:
        counters, version, weights_ref = links.start()  # publishes the starting weights
    except BaseException:  # a learner that cannot start (LearnerDeviceError, a crash): no actor outlives it
        links.close()
        raise
    if resume_from is not None:
        # A crashed driver may have logged updates past its last checkpoint: the resumed run logs them again.
        run_dir.drop_records_after(counters.updates, counters.env_steps)
    pool = probe_pool(config, scenario, names)
    board = open_board(config, run_dir, None if resume_from is None else counters.env_steps)
    loop = TrainingLoop(config, links, LoopOutputs(run_dir, metrics, recorder, board), pool,
                        StartingPoint(counters, version, weights_ref), on_progress, on_eval)
    return loop, links, pool


def run_training(
    config: RunConfig,
    run_dir: RunDirectory,
    *,
    resume_from: Path | None = None,
    on_progress: Callable[[Progress], None] | None = None,
    stop: threading.Event | None = None,
    recorder: RunRecorder | None = None,
    on_eval: Callable[[dict[str, Any]], None] | None = None,
) -> Progress:
    """Train until a limit is reached or ``stop`` is set; always ends with a checkpoint.

    Ray must already be initialised (``actors.cluster.start_ray``). ``resume_from``: the learner checkpoint to
    continue from (``learner.checkpoint.readable_checkpoint`` picks it), None for a fresh run. ``recorder``:
    where the run's registry record, heartbeats, published policies and evaluations go (``runstore``).
    ``on_eval``: called with each greedy evaluation's record (the line ``eval.jsonl`` gets, the final one
    included), as a sweep's trial reports it to Ray Tune (``actors.sweep_trial``).
    Raises LearnerDiedError (the learner died beyond its restarts), WeightStoreLostError and CapacityLostError
    (after the final checkpoint and policy are written).
    """
    stop, recorder = stop or threading.Event(), recorder or NullRecorder()
    loop, links, pool = connect(config, run_dir, resume_from, recorder, on_progress, on_eval)
    recorder.started(run_config_dict(config), str(run_dir.root))
    try:
        loop.run(list(links.workers), stop)
        loop.finish()
        if loop.store_lost:
            raise WeightStoreLostError(f"the weight store is gone; final checkpoint in {run_dir.checkpoints}")
        if loop.capacity.exhausted:
            raise CapacityLostError(f"no node could hold a rollout worker for cluster.capacity_wait_seconds="
                                    f"{config.cluster.capacity_wait_seconds:g} s; final checkpoint in {run_dir.checkpoints}")
        recorder.stopped(RunStatus.STOPPED if stop.is_set() else RunStatus.FINISHED)
        return loop.progress
    except BaseException:
        recorder.stopped(RunStatus.FAILED)
        raise
    finally:
        if loop.board is not None:
            loop.board.close()
        if pool is not None:
            pool.close()
        links.close()
