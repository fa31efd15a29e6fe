"""The one wiring function of a training run: the whole dataflow in one place.

    rollout actors --batch refs--> bounded queue --> learner actor --weights ref--> weight store
          ^                                                                              |
          +---------------------------- pull newest version ----------------------------+
    rollout actors --probe requests--> probe pool --label batches--> learner (scoring replay)

The driver never touches trajectory data: it moves object references. Every
queue is bounded (one rollout in flight per worker, ``max_queued_batches``
batches waiting, one update in flight, the probe pool's own bounds), so the
object store holds a constant number of batches and weight copies however
long the run. A rollout actor that dies is recreated and the run goes on; a
learner that dies ends the run (resume it from its last checkpoint).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import ray
from ray.exceptions import RayActorError

from actors.evaluation import EVAL_SEED, EvalResult, evaluate_weights
from actors.metrics import RunMetrics
from actors.probe_pool import PoolConfig, ProbePool
from actors.ray_actors import learner_actor, probe_actor, rollout_actor, weight_store_actor
from actors.run_config import RunConfig, run_config_dict
from actors.run_dir import RunDirectory
from env_server.scenarios import Scenario, apply_overrides, get_scenario
from learner.batch import EpisodeStats
from learner.checkpoint import checkpoint_path, prune_checkpoints
from runstore.base import RunStatus
from runstore.recorder import NullRecorder, RunRecorder


class LearnerDiedError(RuntimeError):
    """The learner actor died; the run can be resumed from its last checkpoint."""


@dataclass
class Progress:
    """What a user watches during a run (the progress line and ``metrics.jsonl``)."""

    env_steps: int = 0
    agent_steps: int = 0
    updates: int = 0
    episodes: int = 0
    wall_seconds: float = 0.0
    steps_per_second: float = 0.0
    success_rate: float = 0.0
    reach_rate: float = 0.0
    mean_return: float = 0.0
    policy_version: int = 0
    worker_version: int = -1
    policy_lag: float = 0.0
    dropped_batches: int = 0
    worker_restarts: int = 0
    probe_labels: int = 0
    probe_label_lag: float = 0.0
    probe_restarts: int = 0
    label_replay: int = 0
    losses: dict[str, float] = field(default_factory=dict)
    last_eval: EvalResult | None = None

    def as_dict(self) -> dict[str, Any]:
        data = {k: v for k, v in self.__dict__.items() if k != "last_eval"}
        data["eval"] = None if self.last_eval is None else self.last_eval.summary()
        return data


@dataclass(frozen=True)
class ActorNames:
    """Ray names of a run's actors (unique per run directory), so tools and tests can find them."""

    run: str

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


class _RecentEpisodes:
    """Success / reach / return over the last ``size`` finished episodes."""

    def __init__(self, size: int = 100) -> None:
        self.success: deque[float] = deque(maxlen=size)
        self.reach: deque[float] = deque(maxlen=size)
        self.returns: deque[float] = deque(maxlen=size)

    def add(self, stats: EpisodeStats) -> None:
        self.success.extend(stats.success.astype(float).tolist())
        self.reach.extend(stats.reach_rate.tolist())
        self.returns.extend(stats.returns.tolist())

    def means(self) -> tuple[float, float, float]:
        if not self.success:
            return 0.0, 0.0, 0.0
        return float(np.mean(self.success)), float(np.mean(self.reach)), float(np.mean(self.returns))


def run_training(
    config: RunConfig,
    run_dir: RunDirectory,
    *,
    resume_from: Path | None = None,
    on_progress: Callable[[Progress], None] | None = None,
    stop: threading.Event | None = None,
    recorder: RunRecorder | None = None,
) -> Progress:
    """Train until a limit is reached or ``stop`` is set; always ends with a checkpoint.

    Ray must already be initialised (``actors.cluster.start_ray``). ``resume_from``: the learner checkpoint to
    continue from (``learner.checkpoint.readable_checkpoint`` picks it), None for a fresh run. ``recorder``:
    where the run's registry record, heartbeats, published policies and evaluations go (``runstore``).
    """
    stop = stop or threading.Event()
    recorder = recorder or NullRecorder()
    scenario = resolve_scenario(config)
    metrics = RunMetrics()
    if config.cluster.metrics_port:
        metrics.serve(config.cluster.metrics_port)
    ckpt = resume_from

    names = ActorNames(run_dir.root.name)
    store = weight_store_actor().options(name=names.store).remote()
    learner = learner_actor(config).options(name=names.learner).remote(config, None if ckpt is None else str(ckpt))
    counters = ray.get(learner.counters_at_start.remote())
    if ckpt is not None:
        # A crashed driver may have logged updates past its last checkpoint: the resumed run logs them again.
        run_dir.drop_records_after(int(counters.get("updates", 0)), int(counters.get("env_steps", 0)))
    version, weights = ray.get(learner.weights.remote())
    weights_ref = ray.put(weights)
    ray.get(store.publish.remote(version, [weights_ref]))

    rollout_cls = rollout_actor(config)
    generation: dict[int, int] = {}

    def new_worker(i: int) -> Any:
        # A replacement gets a fresh name: the dead actor's name may not be released yet.
        generation[i] = generation.get(i, -1) + 1
        return rollout_cls.options(name=names.rollout(i, generation[i])).remote(i, scenario, config, store)

    workers = {i: new_worker(i) for i in range(config.rollout.num_workers)}
    in_flight: dict[Any, int] = {}  # info ref -> worker id
    batch_of: dict[Any, Any] = {}  # info ref -> batch ref

    def launch(i: int) -> None:
        batch_ref, info_ref = workers[i].rollout_with_info.options(num_returns=2).remote()
        in_flight[info_ref] = i
        batch_of[info_ref] = batch_ref

    for i in workers:
        launch(i)

    pool: ProbePool | None = None
    if config.probe.num_workers:
        probe_cls = probe_actor(config)
        pool = ProbePool(
            lambda slot: probe_cls.options(name=f"{names.probe(slot)}@{time.monotonic_ns()}").remote(
                scenario, config.probe.labels, layout_seed=config.map_seed, obs_boxes=config.model.obs_boxes,
                seed=config.seed * 1000 + 500 + slot,
            ),
            PoolConfig(num_actors=config.probe.num_workers, max_in_flight_per_actor=config.probe.max_in_flight,
                       queue_capacity=config.probe.max_queued),
        )

    progress = Progress(
        env_steps=int(counters.get("env_steps", 0)),
        agent_steps=int(counters.get("agent_steps", 0)),
        updates=int(counters.get("updates", 0)),
        episodes=int(counters.get("episodes", 0)),
        policy_version=version,
    )
    elapsed_before = float(counters.get("wall_seconds", 0.0))
    recent = _RecentEpisodes()
    queue: deque[Any] = deque()
    parked: deque[int] = deque()  # workers held back while the batch queue is full (flow control)
    update: tuple[Any, Any] | None = None  # (report ref, weights ref) of the update in flight
    evaluation: Any = None  # ref of the evaluation task in flight
    eval_task = ray.remote(num_cpus=0)(evaluate_weights)
    start = time.monotonic()
    window_start, window_steps = start, 0
    lags: deque[int] = deque(maxlen=50)

    def counters_now() -> dict[str, float]:
        return {
            "env_steps": progress.env_steps, "agent_steps": progress.agent_steps, "updates": progress.updates,
            "episodes": progress.episodes, "wall_seconds": elapsed_before + time.monotonic() - start,
        }

    def saved(ref: Any) -> None:
        """Wait for a checkpoint write, then prune: never more than keep_checkpoints stay behind."""
        ray.get(ref)
        prune_checkpoints(run_dir.checkpoints, config.limits.keep_checkpoints)

    def checkpoint(block: bool) -> Any:
        path = checkpoint_path(run_dir.checkpoints, progress.updates)
        ref = learner.save.remote(str(path), counters_now())
        if block:
            saved(ref)
        return ref

    pending_save: Any = None
    recorder.started(run_config_dict(config), str(run_dir.root))
    try:
        while not stop.is_set():
            recorder.beat("driver")
            if progress.env_steps >= config.limits.env_steps:
                break
            if config.limits.minutes and time.monotonic() - start >= 60.0 * config.limits.minutes:
                break
            waitables = list(in_flight) + ([update[0]] if update else []) + ([evaluation] if evaluation else [])
            waitables += [pending_save] if pending_save is not None else []
            ready, _ = ray.wait(waitables, num_returns=1, timeout=0.5)
            for ref in ready:
                if ref is pending_save:  # prune as soon as a checkpoint is complete
                    saved(pending_save)
                    pending_save = None
                elif ref in in_flight:
                    i = in_flight.pop(ref)
                    batch_ref = batch_of.pop(ref)
                    try:
                        info = ray.get(ref)
                    except RayActorError:
                        workers[i] = new_worker(i)
                        metrics.worker_restarts.labels(role="rollout").inc()
                        progress.worker_restarts += 1
                        launch(i)
                        continue
                    recorder.beat(f"rollout-{i}")
                    metrics.record_rollout(i, info)
                    queue.append(batch_ref)
                    if config.rollout.flow_control and len(queue) >= config.rollout.max_queued_batches:
                        parked.append(i)  # resumes as soon as the learner takes a batch
                    else:
                        launch(i)  # never waits for new weights: it pulls whatever version is newest
                    while len(queue) > config.rollout.max_queued_batches:
                        queue.popleft()
                        metrics.batches_dropped.inc()
                        progress.dropped_batches += 1
                    progress.worker_version = max(progress.worker_version, info["version"])
                    if pool is not None:
                        for request in info["probe_requests"]:
                            pool.submit(request)
                    recent.add(info["episodes"])
                    progress.episodes += info["episodes"].count
                    metrics.episodes.inc(info["episodes"].count)
                elif update is not None and ref == update[0]:
                    try:
                        report = ray.get(ref)
                    except RayActorError as err:
                        raise LearnerDiedError(str(err)) from None
                    if not report["dropped"]:
                        published = time.perf_counter()
                        ray.get(store.publish.remote(report["version"], [update[1]]))
                        metrics.broadcast_seconds.observe(time.perf_counter() - published)
                        weights_ref = update[1]
                        recorder.beat("learner")
                        if recorder.policy_due(report["version"]):
                            recorder.policy(report["version"], _with_run_config(ray.get(weights_ref), config))
                        progress.updates += 1
                        progress.env_steps += report["env_steps"]
                        progress.agent_steps += report["agent_steps"]
                        window_steps += report["env_steps"]
                        metrics.env_steps.inc(report["env_steps"])
                        metrics.agent_steps.inc(report["agent_steps"])
                        metrics.updates.inc()
                        metrics.update_seconds.observe(report["seconds"])
                        metrics.record_losses(report["losses"])
                        progress.losses = report["losses"]
                        progress.label_replay = report["label_replay"]
                        if progress.updates % config.limits.checkpoint_every == 0:
                            if pending_save is not None:
                                saved(pending_save)
                            pending_save = checkpoint(block=False)
                        if config.limits.eval_every and progress.updates % config.limits.eval_every == 0 and evaluation is None:
                            evaluation = eval_task.remote(weights_ref, scenario, config.map_seed,
                                                          config.limits.eval_episodes, EVAL_SEED + progress.updates)
                    else:
                        metrics.batches_dropped.inc()
                        progress.dropped_batches += 1
                    lags.append(report["lag"])
                    metrics.policy_lag.observe(report["lag"])
                    progress.policy_version = report["version"]
                    metrics.policy_version.set(report["version"])
                    update = None
                    _report(progress, recent, metrics, lags, elapsed_before + time.monotonic() - start,
                            window_steps / max(time.monotonic() - window_start, 1e-9), run_dir, on_progress)
                    recorder.progress(progress.as_dict())
                    if time.monotonic() - window_start > 10.0:
                        window_start, window_steps = time.monotonic(), 0
                elif ref == evaluation:
                    progress.last_eval = ray.get(ref)
                    metrics.record_eval(progress.last_eval.success_rate, progress.last_eval.reach_rate)
                    recorder.evaluation(run_dir.append_eval(progress.last_eval, progress.env_steps,
                                                            elapsed_before + time.monotonic() - start))
                    evaluation = None
            if pool is not None:
                labels = pool.poll()
                if labels:
                    recorder.beat("probe_pool")
                    learner.add_labels.remote(labels)
                    stats = pool.stats
                    metrics.probe_labels.inc(sum(b.labels_computed for b in labels))
                    for label_batch in labels:
                        metrics.probe_seconds.observe(label_batch.compute_seconds)
                    metrics.probe_label_lag.set(stats.label_lag_mean)
                    progress.probe_labels = stats.labels
                    progress.probe_label_lag = stats.label_lag_mean
                    progress.probe_restarts = stats.restarts
                metrics.queue_depth.labels(queue="probe_requests").set(pool.stats.queued)
                metrics.queue_depth.labels(queue="probe_in_flight").set(pool.stats.in_flight)
                metrics.record_probe_outcomes({"submitted": pool.stats.submitted, "dropped": pool.stats.dropped,
                                               "completed": pool.stats.completed, "lost": pool.stats.lost})
            if update is None and queue:
                batch_ref = queue.popleft()
                if parked:
                    launch(parked.popleft())
                report_ref, new_weights_ref = learner.update.options(num_returns=2).remote(batch_ref)
                update = (report_ref, new_weights_ref)
            metrics.queue_depth.labels(queue="batches").set(len(queue))
            metrics.queue_depth.labels(queue="rollouts_in_flight").set(len(in_flight))
            metrics.queue_depth.labels(queue="rollouts_parked").set(len(parked))
            metrics.record_store(recorder.outbox())
        if update is not None:
            ray.get(update[0])  # let the update in flight finish; its batch is not counted
        if pending_save is not None:
            saved(pending_save)
        checkpoint(block=True)
        final_version, final_weights = ray.get(learner.weights.remote())
        run_dir.write_policy(_with_run_config(final_weights, config))
        recorder.policy(final_version, run_dir.policy_path.read_bytes())
        final = eval_task.remote(ray.put(final_weights), scenario, config.map_seed, config.limits.eval_episodes, EVAL_SEED)
        progress.last_eval = ray.get(final)
        metrics.record_eval(progress.last_eval.success_rate, progress.last_eval.reach_rate)
        recorder.evaluation(run_dir.append_eval(progress.last_eval, progress.env_steps,
                                                elapsed_before + time.monotonic() - start))
        run_dir.write_metrics(metrics.exposition())
        recorder.stopped(RunStatus.STOPPED if stop.is_set() else RunStatus.FINISHED)
        return progress
    except BaseException:
        recorder.stopped(RunStatus.FAILED)
        raise
    finally:
        if pool is not None:
            pool.close()
        for handle in (*workers.values(), learner, store):
            ray.kill(handle)


def _report(
    progress: Progress,
    recent: _RecentEpisodes,
    metrics: RunMetrics,
    lags: deque[int],
    wall: float,
    steps_per_second: float,
    run_dir: RunDirectory,
    on_progress: Callable[[Progress], None] | None,
) -> None:
    progress.success_rate, progress.reach_rate, progress.mean_return = recent.means()
    progress.wall_seconds = wall
    progress.steps_per_second = steps_per_second
    progress.policy_lag = float(np.mean(lags)) if lags else 0.0
    metrics.success_rate.set(progress.success_rate)
    metrics.reach_rate.set(progress.reach_rate)
    metrics.episode_return.set(progress.mean_return)
    run_dir.append_metrics(progress.as_dict())
    if on_progress is not None:
        on_progress(progress)


def _with_run_config(weights: bytes, config: RunConfig) -> bytes:
    """The final policy weights with the run's config in their metadata (what ``policies/*.safetensors`` ship)."""
    import json

    from learner.policy import with_metadata

    return with_metadata(weights, {"run_config": json.dumps(run_config_dict(config), default=str),
                                   "scenario": config.scenario, "map_seed": str(config.map_seed)})
