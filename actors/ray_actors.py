"""Thin Ray actors around the plain classes (rollout worker, learner trainer, weight store).

``ray.remote`` is applied inside factory functions, never at import, so
importing this module starts nothing and the plain classes stay testable
in-process. The actors hold Ray handles; the plain classes they wrap do not.

Restarts (docs/SERVICE.md, "Faults"): the learner and the weight store are
created with Ray's ``max_restarts``, so Ray re-runs their constructors after a
crash; a restarted learner loads the newest readable checkpoint of the run.
Rollout and probe actors are replaced by the driver and the probe pool (a
replacement gets a new name and seed slot, which Ray's restart cannot give).
"""

from __future__ import annotations

import time
import uuid
from typing import Any

import ray
import torch

from actors.messages import RolloutInfo, RunCounters, UpdateReport
from actors.probe import probe_actor_class
from actors.rollout import RolloutWorker
from actors.run_config import ClusterConfig, RunConfig, rollout_settings
from actors.weights import WeightStore
from common.input_error import InputError
from env_server.scenarios import Scenario
from common.seeds import Stream, stream_seed
from learner.batch import TrajectoryBatch
from learner.checkpoint import load_checkpoint, readable_checkpoint, save_checkpoint
from learner.device import REMEDY, cuda_problem
from learner.label_batch import LabelBatch
from learner.policy import Policy
from learner.trainer import Trainer


class RolloutActor:
    """A rollout worker that pulls the newest weights from the store before every batch."""

    def __init__(self, worker_id: int, scenario: Scenario, config: RunConfig, store: Any) -> None:
        settings = rollout_settings(config, seed=stream_seed(config.seed, Stream.ROLLOUT, worker_id))
        self.worker = RolloutWorker(worker_id, scenario, settings, config.model, config.grouping)
        self.worker_id = worker_id
        self.store = store
        self._finished: float | None = None  # when the previous batch was handed back

    def _pull(self) -> None:
        # The store is created with max_task_retries: while it restarts, this call waits for it, and a
        # restarted store that has nothing yet answers None (the worker goes on with the weights it has).
        newer = ray.get(self.store.latest.remote(self.worker.version))
        if newer is not None:
            version, (ref,) = newer
            self.worker.set_weights(ray.get(ref))

    def rollout(self) -> TrajectoryBatch:
        self._pull()
        return self.worker.rollout()

    def rollout_with_info(self) -> tuple[TrajectoryBatch, RolloutInfo]:
        """The batch (for the learner, by reference) and its summary with the probe requests (for the driver)."""
        started = time.perf_counter()
        self._pull()
        pulled = time.perf_counter()
        batch, requests = self.worker.rollout_with_probes()
        finished = time.perf_counter()
        # idle: from handing back the previous batch to this call (Ray's transport of both, the driver's turn).
        phases = {"idle": 0.0 if self._finished is None else started - self._finished, "weights": pulled - started,
                  **self.worker.phases}
        self._finished = finished
        return batch, RolloutInfo(self.worker_id, batch.policy_version, batch.env_steps, batch.episodes,
                                  tuple(requests), pulled - started, finished - pulled, phases,
                                  self.worker.curriculum_radius)

    def version(self) -> int:
        return self.worker.version


class LearnerDeviceError(InputError):
    """The learner was given a GPU (``cluster.learner_num_gpus``) that torch on its node cannot use."""


def learner_device_problem(num_gpus: float) -> str | None:
    """In the learner's process: None, or the one-line reason why the GPUs Ray gave it are of no use to torch."""
    problem = cuda_problem(num_gpus)
    if problem is None:
        return None
    return (f"cluster.learner_num_gpus={num_gpus:g}: Ray gave the learner a GPU on node "
            f"{ray.util.get_node_ip_address()}, but {problem} there; {REMEDY}")


class LearnerActor:
    """A :class:`learner.trainer.Trainer` in its own process: updates from batch references.

    ``checkpoint``: what a fresh actor starts from (None: new weights). ``checkpoint_dir``: where a
    restarted one (Ray re-runs this constructor after a crash) finds the newest readable checkpoint.
    With ``cluster.learner_num_gpus > 0`` the networks go on CUDA; when torch on the node cannot use
    the GPU (a CPU build of torch, no driver) the actor builds nothing and :meth:`device_problem`
    says why (the driver asks first and ends the run with that one line, never training on the CPU
    instead of the GPU that was asked for).
    """

    def __init__(self, config: RunConfig, checkpoint: str | None, checkpoint_dir: str) -> None:
        self.problem = learner_device_problem(config.cluster.learner_num_gpus)
        if self.problem is not None:
            return
        torch.set_num_threads(config.learner.threads)
        torch.manual_seed(config.seed)
        device = "cuda" if config.cluster.learner_num_gpus > 0 else "cpu"
        policy = Policy(config.model, config.grouping, seed=config.seed).to(device)
        self.trainer = Trainer.build(config.algorithm.value, policy, config.learner, config.loss, config.baselines,
                                     config.probe.window, seed=config.seed)
        self.counters = RunCounters()
        self._finished: float | None = None  # when the previous update was handed back
        self.incarnation_id = uuid.uuid4().hex  # tells the driver whether the process is new (a restart)
        if ray.get_runtime_context().was_current_actor_reconstructed:
            newest, _skipped = readable_checkpoint(checkpoint_dir)
            checkpoint = checkpoint if newest is None else str(newest)
        if checkpoint is not None:
            payload = load_checkpoint(checkpoint)
            self.trainer.load_state_dict(payload["learner"])
            self.counters = RunCounters.from_dict(payload["counters"])

    def device_problem(self) -> str | None:
        """None, or why this learner could not use its GPU (then no other method may be called)."""
        return self.problem

    def add_labels(self, batches: list[LabelBatch]) -> int:
        """Labelled samples from the probe pool (late ones too) into the scoring replay; returns its size."""
        return self.trainer.add_labels(batches)

    def update(self, batch: TrajectoryBatch) -> tuple[UpdateReport, bytes | None]:
        started = time.perf_counter()
        result = self.trainer.step(batch)
        stepped = time.perf_counter()
        stats = result.stats
        weights = None if stats.dropped else self.trainer.weights()
        finished = time.perf_counter()
        # idle: from handing back the previous update to this call (waiting for a batch, Ray's transport).
        phases = {"idle": 0.0 if self._finished is None else started - self._finished, **stats.phases,
                  "scoring": max(0.0, stepped - started - stats.seconds), "weights": finished - stepped}
        self._finished = finished
        report = UpdateReport(stats.version, stats.lag, stats.dropped, stats.seconds, batch.env_steps,
                              batch.agent_steps, result.losses, len(self.trainer.replay), phases)
        return report, weights

    def weights(self) -> tuple[int, bytes]:
        return self.trainer.version, self.trainer.weights()

    def eval_weights(self) -> bytes:
        """The weights greedy play is evaluated with (the moving average with ``learner.ema_decay``)."""
        return self.trainer.eval_weights()

    def final_weights(self) -> tuple[int, bytes]:
        """The version and the weights of the run's final policy file (its evaluation weights)."""
        return self.trainer.version, self.trainer.eval_weights()

    def continue_versions_after(self, version: int) -> int:
        """After a restart: number new weights after ``version`` (the newest the workers may hold)."""
        self.trainer.continue_versions_after(version)
        return self.trainer.version

    def save(self, path: str, counters: RunCounters) -> str:
        payload = {"learner": self.trainer.state_dict(), "counters": counters.as_dict(), "saved_at": time.time()}
        return str(save_checkpoint(payload, path))

    def incarnation(self) -> str:
        """A new value in every process this actor runs in (Ray's restarts included)."""
        return self.incarnation_id

    def counters_at_start(self) -> RunCounters:
        """The counters of the checkpoint this actor (or its restart) loaded; zeros for a fresh run."""
        return self.counters


def rollout_actor(config: RunConfig) -> Any:
    """The Ray actor class of rollout workers, sized and placed by the config."""
    return ray.remote(num_cpus=config.rollout.num_cpus, resources=config.placement.request("rollout"))(RolloutActor)


def learner_actor(config: RunConfig) -> Any:
    # No task retries: an update in flight when the learner dies is lost with its batch (the driver sees
    # the error and waits for the restart); retrying it on the restored learner would apply it twice.
    return ray.remote(num_cpus=config.cluster.learner_num_cpus, num_gpus=config.cluster.learner_num_gpus,
                      resources=config.placement.request("learner"),
                      max_restarts=config.cluster.max_learner_restarts, max_task_retries=0)(LearnerActor)


def probe_actor(config: RunConfig) -> Any:
    """Probe actors: the ProbePool restarts dead ones itself, so Ray does not."""
    return probe_actor_class(num_cpus=config.probe.num_cpus, max_restarts=0, resources=config.placement.request("probe"))


def weight_store_actor(config: RunConfig | None = None) -> Any:
    # The store only moves references: it needs no CPU of its own. Its calls are idempotent (publish
    # ignores stale versions, latest only reads), so Ray retries them across a restart (-1: as often as
    # it restarts); the restarted store is empty until the driver publishes again. It sits on the learner's
    # node (placement.learner): the node the run cannot do without anyway.
    restarts = (ClusterConfig() if config is None else config.cluster).max_store_restarts
    resources = {} if config is None else config.placement.request("learner")
    return ray.remote(num_cpus=0, max_restarts=restarts, max_task_retries=-1, resources=resources)(WeightStore)
