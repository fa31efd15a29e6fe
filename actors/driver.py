"""The driver's event loop: one small handler per event, over a port to the actors.

The loop waits on whatever is in flight (rollouts, the update, an evaluation, a checkpoint write) and
hands each completion to its handler: ``on_rollout_done`` queues the batch and relaunches (or parks)
the worker, ``on_update_done`` publishes the weights and counts, and starts a checkpoint or an
evaluation when one is due, ``on_eval_done`` logs it, ``on_labels`` passes probe labels on. Faults
have their handlers too (docs/SERVICE.md, "Faults"): ``on_rollout_lost`` replaces the worker,
``on_learner_lost`` takes the restarted learner back from its checkpoint, ``on_store_lost`` ends the
run with a final checkpoint. The actors are reached only through :class:`actors.loop_ports.Links`
(``actors.wiring.RayLinks`` in the service, plain fakes in the tests), so every handler runs without Ray.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from ray.exceptions import ObjectLostError, RayActorError, RayTaskError

from actors.capacity import CapacityWatch
from actors.checkpoints import CheckpointSchedule
from actors.evaluation import EVAL_SEED, EvalResult
from actors.loop_ports import Links, LoopOutputs, ProbeSource, StartingPoint
from actors.messages import RolloutInfo, UpdateReport
from actors.progress import Progress, RecentEpisodes, StepRate
from actors.run_config import RunConfig, run_config_dict, with_run_config
from learner.label_batch import LabelBatch


class LearnerDiedError(RuntimeError):
    """The learner died more often than ``cluster.max_learner_restarts``; resume from its last checkpoint."""


class WeightStoreLostError(RuntimeError):
    """The weight store is gone for good; the run ended with a final checkpoint and policy."""


class CapacityLostError(RuntimeError):
    """No rollout worker could run for ``cluster.capacity_wait_seconds``; the run ended with a final checkpoint."""


class TrainingLoop:
    """The driver's state and its handlers (module docstring)."""

    def __init__(self, config: RunConfig, links: Links, outputs: LoopOutputs, pool: ProbeSource | None,
                 starting: StartingPoint, on_progress: Callable[[Progress], None] | None = None,
                 on_eval: Callable[[dict[str, Any]], None] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.config, self.links, self.pool = config, links, pool
        self.run_dir, self.metrics, self.recorder, self.board = (
            outputs.run_dir, outputs.metrics, outputs.recorder, outputs.board)
        run_dir, counters, version = outputs.run_dir, starting.counters, starting.version
        self.on_progress, self.clock, self.on_eval = on_progress, clock, on_eval
        self.progress = Progress(policy_version=version)
        self.progress.set_counters(counters)
        self.elapsed_before = counters.wall_seconds
        self.start = clock()
        self.rate = StepRate(self.start)
        self.recent = RecentEpisodes()
        self.lags: deque[int] = deque(maxlen=50)
        self.radii: dict[int, int] = {}  # worker id -> its start-curriculum radius (-1: done)
        self.queue: deque[Any] = deque()  # batch refs waiting for the learner
        self.parked: deque[int] = deque()  # workers held back while the batch queue is full (flow control)
        self.rollouts: dict[Any, tuple[int, Any]] = {}  # info ref -> (worker id, batch ref)
        self.update: tuple[Any, Any] | None = None  # (report ref, weights ref) of the update in flight
        self.evaluation: Any = None  # ref of the evaluation in flight
        self.evaluated: Any = None  # ref of the weights it evaluates
        best = run_dir.best_record()
        self.best_success = -1.0 if best is None else float(best["success_rate"])  # kept across resumes
        self.weights_ref = starting.weights_ref  # the newest published weights
        self.published = version  # their version
        self.checkpoints = CheckpointSchedule(run_dir.checkpoints, config.limits.checkpoint_every,
                                              config.limits.keep_checkpoints, links.get)
        self.store_lost = False
        self.capacity = CapacityWatch(config.cluster.capacity_wait_seconds, clock, _rollout_needs(config))

    def wall(self) -> float:
        return self.elapsed_before + self.clock() - self.start

    def launch(self, worker_id: int) -> None:
        batch_ref, info_ref = self.links.launch_rollout(worker_id)
        self.rollouts[info_ref] = (worker_id, batch_ref)
        self.capacity.launched(worker_id)

    def _save(self, path: Path) -> Any:
        return self.links.save(path, self.progress.counters(self.wall()))

    # -- handlers ----------------------------------------------------------------------------------------

    def on_rollout_done(self, batch_ref: Any, info: RolloutInfo) -> None:
        i, limit = info.worker_id, self.config.rollout.max_queued_batches
        self.capacity.returned(i)
        self.recorder.beat(f"rollout-{i}")
        self.metrics.record_rollout(info)
        self.progress.add_phases("rollout", info.phases)
        self.radii[i] = info.curriculum_radius
        active = [r for r in self.radii.values() if r >= 0]
        self.progress.curriculum_radius = min(active) if active else -1
        self.queue.append(batch_ref)
        if self.config.rollout.synchronous:
            self.parked.append(i)  # resumes once the update of this batch has published its weights
        elif self.config.rollout.flow_control and len(self.queue) >= limit:
            self.parked.append(i)  # resumes as soon as the learner takes a batch
        else:
            self.launch(i)  # never waits for new weights: it pulls whatever version is newest
        while len(self.queue) > limit:
            self.queue.popleft()
            self._dropped()
        self.progress.worker_version = max(self.progress.worker_version, info.version)
        if self.pool is not None:
            for request in info.probe_requests:
                self.pool.submit(request)
        self.recent.add(info.episodes)
        self.progress.episodes += info.episodes.count
        self.metrics.episodes.inc(info.episodes.count)

    def on_rollout_lost(self, worker_id: int) -> None:
        self.links.replace_rollout(worker_id)
        self.metrics.worker_restarts.labels(role="rollout").inc()
        self.progress.worker_restarts += 1
        self.launch(worker_id)

    def on_update_done(self, report: UpdateReport, weights_ref: Any) -> None:
        self.update = None
        p = self.progress
        self.metrics.record_phases("learner", report.phases)
        p.add_phases("learner", report.phases)
        if report.dropped:
            self._dropped()
        else:
            self._publish(report.version, weights_ref)
            self.recorder.beat("learner")
            if self.recorder.policy_due(report.version):
                self.recorder.policy(report.version, with_run_config(self.links.get(weights_ref), self.config))
            p.updates += 1
            p.env_steps += report.env_steps
            p.agent_steps += report.agent_steps
            self.rate.add(report.env_steps)
            self.metrics.env_steps.inc(report.env_steps)
            self.metrics.agent_steps.inc(report.agent_steps)
            self.metrics.updates.inc()
            self.metrics.update_seconds.observe(report.seconds)
            self.metrics.record_losses(report.losses)
            p.losses, p.label_replay = report.losses, report.label_replay
            if self.checkpoints.due(p.updates):
                self.checkpoints.start(p.updates, self._save)
            if self.config.limits.eval_every and p.updates % self.config.limits.eval_every == 0:
                self.on_eval_due()
        self.lags.append(report.lag)
        self.metrics.policy_lag.observe(report.lag)
        if self.config.rollout.synchronous:
            while self.parked:  # the new weights are in the store: sample the next batches with them
                self.launch(self.parked.popleft())
        p.policy_version = report.version
        self.metrics.policy_version.set(report.version)
        if not report.dropped:  # one progress record per update: a dropped batch shows in the next one's count
            self.report()

    def on_eval_due(self) -> None:
        if self.evaluation is None:  # one evaluation at a time: a due one is skipped while one runs
            self.evaluated = self.links.eval_weights(self.weights_ref)
            self.evaluation = self.links.start_eval(self.evaluated, EVAL_SEED + self.progress.updates)

    def on_eval_done(self, result: EvalResult, weights_ref: Any) -> None:
        """Log an evaluation of the weights ``weights_ref``; the best one so far keeps its weights."""
        self.evaluation = None
        self.progress.last_eval = result
        self.metrics.record_eval(result.success_rate, result.reach_rate)
        record = self.run_dir.append_eval(result, self.progress.env_steps, self.wall())
        self.recorder.evaluation(record)
        if self.board is not None:
            self.board.evaluation(record)
        if result.success_rate > self.best_success:
            self.best_success = result.success_rate
            self.run_dir.write_best(with_run_config(self.links.get(weights_ref), self.config),
                                    {**record, "policy_version": result.version})
        if self.on_eval is not None:  # last: a sweep's trial may block here while Tune decides on the record
            self.on_eval(record)

    def on_labels(self, labels: list[LabelBatch]) -> None:
        self.recorder.beat("probe_pool")
        self.links.add_labels(labels)
        self.metrics.probe_labels.inc(sum(b.labels_computed for b in labels))
        for label_batch in labels:
            self.metrics.probe_seconds.observe(label_batch.compute_seconds)

    def on_learner_lost(self) -> None:
        """Ray restarts the learner from the newest readable checkpoint; the run goes on from its counters.

        Lost: the update in flight, the updates since that checkpoint, the scoring replay (refilled by the
        probe pool). The records past the checkpoint are dropped so that ``metrics.jsonl`` stays monotonic.
        """
        self.update = None
        self.checkpoints.abandon()
        p = self.progress
        try:  # Ray counts the restarts: beyond cluster.max_learner_restarts the actor stays dead
            restarted = self.links.restarted_learner(p.policy_version)
        except RayActorError:
            raise LearnerDiedError(f"not restarted after {p.learner_restarts} restarts, "
                                   f"cluster.max_learner_restarts={self.config.cluster.max_learner_restarts}") from None
        if restarted is None:  # the same process came back: only the update in flight is lost
            return
        counters, version, weights_ref = restarted
        p.learner_restarts += 1
        self.metrics.worker_restarts.labels(role="learner").inc()
        p.set_counters(counters)
        self.run_dir.drop_records_after(counters.updates, counters.env_steps)
        if self.board is not None:
            self.board.rewind(counters.env_steps)
        p.policy_version = version
        self._publish(version, weights_ref)

    def on_batch_lost(self) -> None:
        """The update's batch was in the object store of a node that died (it had not reached the learner's):
        nothing was learned from it and it is not counted; the run goes on with the next batch."""
        self.update = None
        self._dropped()

    def on_store_lost(self) -> None:
        """The weight store did not come back: end the run (the final checkpoint does not need the store)."""
        self.store_lost = True

    # -- the loop ----------------------------------------------------------------------------------------

    def _publish(self, version: int, weights_ref: Any) -> None:
        started = time.perf_counter()
        try:
            held = self.links.publish(version, weights_ref)
        except RayActorError:
            self.on_store_lost()
            return
        self.metrics.broadcast_seconds.observe(time.perf_counter() - started)
        if held < self.published:  # Ray restarted the store (empty): this publish refilled it
            self.metrics.worker_restarts.labels(role="weight_store").inc()
            self.progress.store_restarts += 1
        self.weights_ref, self.published = weights_ref, version

    def _dropped(self) -> None:
        self.metrics.batches_dropped.inc()
        self.progress.dropped_batches += 1

    def report(self) -> None:
        """The progress record after an update: rates, the progress line, ``metrics.jsonl``, the run store."""
        p, now = self.progress, self.clock()
        p.success_rate, p.reach_rate, p.mean_return = self.recent.means()
        p.wall_seconds, p.steps_per_second = self.wall(), self.rate.rate(now)
        p.policy_lag = float(np.mean(self.lags)) if self.lags else 0.0
        self.metrics.success_rate.set(p.success_rate)
        self.metrics.reach_rate.set(p.reach_rate)
        self.metrics.episode_return.set(p.mean_return)
        record = p.as_dict()
        self.run_dir.append_metrics(record)
        if self.board is not None:
            self.board.progress(record)
        if self.on_progress is not None:
            self.on_progress(p)
        self.recorder.progress(record)
        self.rate.roll(self.clock())

    def done(self, stop: threading.Event) -> bool:
        limits = self.config.limits
        return (stop.is_set() or self.store_lost or self.capacity.exhausted or self.progress.env_steps >= limits.env_steps
                or bool(limits.minutes and self.clock() - self.start >= 60.0 * limits.minutes))

    def waitables(self) -> list[Any]:
        extra = [self.update[0]] if self.update else []
        extra += [r for r in (self.evaluation, self.checkpoints.pending) if r is not None]
        return [*self.rollouts, *extra]

    def dispatch(self, ref: Any) -> None:
        """Hand one completed ref to its handler (the faults to theirs)."""
        if ref is self.checkpoints.pending:  # prune as soon as a checkpoint is complete
            try:
                self.checkpoints.finish()
            except RayActorError:
                self.on_learner_lost()
        elif ref in self.rollouts:
            i, batch_ref = self.rollouts.pop(ref)
            try:
                info = self.links.get(ref)
            except RayTaskError as err:
                if not isinstance(err.cause, RayActorError):
                    raise
                self.on_store_lost()  # the worker is alive; the store it pulls from is gone for good
            except RayActorError:
                self.on_rollout_lost(i)
            else:
                self.on_rollout_done(batch_ref, info)
        elif self.update is not None and ref == self.update[0]:
            try:
                report = self.links.get(ref)
            except RayActorError:
                self.on_learner_lost()
            except (ObjectLostError, RayTaskError) as err:
                if not _lost_with_its_node(err):
                    raise
                self.on_batch_lost()
            else:
                self.on_update_done(report, self.update[1])
        elif ref == self.evaluation:
            self.on_eval_done(self.links.get(ref), self.evaluated)

    def poll_probes(self) -> None:
        if self.pool is None:
            return
        labels = self.pool.poll()
        if labels:
            self.on_labels(labels)
        stats, p = self.pool.stats, self.progress
        if stats.restarts > p.probe_restarts:  # the pool replaced a dead probe actor (its own count)
            self.metrics.worker_restarts.labels(role="probe").inc(stats.restarts - p.probe_restarts)
        p.probe_labels, p.probe_label_lag, p.probe_restarts = stats.labels, stats.label_lag_mean, stats.restarts
        self.metrics.probe_label_lag.set(stats.label_lag_mean)
        self.metrics.queue_depth.labels(queue="probe_requests").set(stats.queued)
        self.metrics.queue_depth.labels(queue="probe_in_flight").set(stats.in_flight)
        self.metrics.record_probe_outcomes({"submitted": stats.submitted, "dropped": stats.dropped,
                                            "completed": stats.completed, "lost": stats.lost})

    def start_next_update(self) -> None:
        if self.update is None and self.queue:
            batch_ref = self.queue.popleft()
            if self.parked and not self.config.rollout.synchronous:
                self.launch(self.parked.popleft())
            self.update = self.links.submit_update(batch_ref)

    def step(self, timeout: float = 0.5) -> None:
        """One turn: wait (bounded, so a stop request is seen) for a completion, dispatch it, feed the learner."""
        self.recorder.beat("driver")
        for ref in self.links.wait(self.waitables(), timeout):
            self.dispatch(ref)
        self.poll_probes()
        self.start_next_update()
        self.capacity.check(learner_idle=self.update is None and not self.queue)
        m = self.metrics
        m.queue_depth.labels(queue="batches").set(len(self.queue))
        m.queue_depth.labels(queue="rollouts_in_flight").set(len(self.rollouts))
        m.queue_depth.labels(queue="rollouts_parked").set(len(self.parked))
        m.record_store(self.recorder.outbox())

    def run(self, workers: Sequence[int], stop: threading.Event) -> None:
        for i in workers:
            self.launch(i)
        while not self.done(stop):
            self.step()

    def finish(self) -> None:
        """The final checkpoint, policy and evaluation (the update in flight finishes; its batch is not counted)."""
        if self.update is not None:
            try:
                self.links.get(self.update[0])
            except RayActorError:
                self.on_learner_lost()
            self.update = None
        try:
            self.checkpoints.finish()
        except RayActorError:
            self.on_learner_lost()
        self.checkpoints.write_now(self.progress.updates, self._save)
        version, weights = self.links.final_weights()
        self.run_dir.write_policy(with_run_config(weights, self.config))
        self.recorder.policy(version, self.run_dir.policy_path.read_bytes())
        if not self.capacity.exhausted:  # an evaluation placed with the rollout nodes would wait for ever
            final = self.links.put(weights)
            self.on_eval_done(self.links.get(self.links.start_eval(final, EVAL_SEED)), final)
        self.run_dir.write_metrics(self.metrics.exposition())


def _rollout_needs(config: RunConfig) -> str:
    """What a rollout worker asks a node for, in words (the capacity watch's lines)."""
    label = config.placement.rollout
    return f"{config.rollout.num_cpus:g} CPU free" + (f" and the resource {label!r}" if label else "")


def _lost_with_its_node(err: Exception) -> bool:
    """Whether a task failed because an object it needed died with its node (Ray cannot rebuild a batch an actor
    made): the error itself, or a task error caused by it."""
    return isinstance(err, ObjectLostError) or isinstance(getattr(err, "cause", None), ObjectLostError)
