"""Thin Ray actors around the plain classes (rollout worker, learner, weight store).

``ray.remote`` is applied inside factory functions, never at import, so
importing this module starts nothing and the plain classes stay testable
in-process. The actors hold Ray handles; the plain classes they wrap do not.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import ray
import torch

from actors.probe import probe_actor_class
from actors.rollout import RolloutWorker
from actors.run_config import RunConfig, rollout_settings
from actors.weights import WeightStore
from env_server.scenarios import Scenario
from learner.batch import TrajectoryBatch
from learner.checkpoint import load_checkpoint, save_checkpoint
from learner.baselines import make_learner
from learner.label_batch import LabelBatch
from learner.scoring_update import ScoringReplay, scoring_step
from learner.policy import Policy
from learner.update import Learner


class RolloutActor:
    """A rollout worker that pulls the newest weights from the store before every batch."""

    def __init__(self, worker_id: int, scenario: Scenario, config: RunConfig, store: Any) -> None:
        settings = rollout_settings(config, seed=config.seed * 1000 + worker_id + 1)
        self.worker = RolloutWorker(worker_id, scenario, settings, config.model, config.grouping)
        self.store = store

    def _pull(self) -> None:
        newer = ray.get(self.store.latest.remote(self.worker.version))
        if newer is not None:
            version, (ref,) = newer
            self.worker.set_weights(ray.get(ref))

    def rollout(self) -> TrajectoryBatch:
        self._pull()
        return self.worker.rollout()

    def rollout_with_info(self) -> tuple[TrajectoryBatch, dict[str, Any]]:
        """The batch (for the learner, by reference) and a small summary with the probe requests (for the driver)."""
        started = time.perf_counter()
        self._pull()
        pulled = time.perf_counter()
        batch, requests = self.worker.rollout_with_probes()
        info = {"episodes": batch.episodes, "version": batch.policy_version, "env_steps": batch.env_steps,
                "probe_requests": requests, "curriculum_radius": self.worker.curriculum_radius,
                # this actor's own figures, pushed with the batch (actors/metrics.py records them per worker)
                "pull_seconds": pulled - started, "rollout_seconds": time.perf_counter() - pulled}
        return batch, info

    def version(self) -> int:
        return self.worker.version


class LearnerActor:
    """The learner in its own process: updates from batch references, returns stats and new weights."""

    def __init__(self, config: RunConfig, checkpoint: str | None) -> None:
        torch.set_num_threads(config.learner.threads)
        torch.manual_seed(config.seed)
        device = "cuda" if config.cluster.learner_num_gpus > 0 and torch.cuda.is_available() else "cpu"
        policy = Policy(config.model, config.grouping, seed=config.seed).to(device)
        self.learner = make_learner(config.algorithm.value, policy, config.learner, config.loss, config.baselines,
                                    seed=config.seed)
        self.replay = ScoringReplay(
            config.learner.label_replay_capacity, config.learner.label_replay_capacity, config.probe.labels.window
        )
        self.scoring_rng = np.random.default_rng(config.seed + 17)
        self.loss_config = config.loss
        self.counters: dict[str, float] = {}
        if checkpoint is not None:
            payload = load_checkpoint(checkpoint)
            self.learner.load_state_dict(payload["learner"])
            self.counters = dict(payload["counters"])

    def add_labels(self, batches: list[LabelBatch]) -> int:
        """Labelled samples from the probe pool (late ones too) into the scoring replay; returns its size."""
        for label_batch in batches:
            self.replay.add(label_batch)
        return len(self.replay)

    def _scoring_steps(self) -> dict[str, float]:
        if not isinstance(self.learner, Learner):  # the baselines have no scoring nets to train
            return {}
        cfg = self.learner.config
        if cfg.scoring_steps == 0 or len(self.replay) < cfg.scoring_batch:
            return {}
        totals: dict[str, float] = {}
        for _ in range(cfg.scoring_steps):
            sample = self.replay.sample(cfg.scoring_batch, cfg.scoring_batch, self.scoring_rng)
            for name, value in scoring_step(self.learner.policy, self.learner.scoring_optimizer, sample,
                                            self.loss_config).items():
                totals[name] = totals.get(name, 0.0) + value / cfg.scoring_steps
        return totals

    def update(self, batch: TrajectoryBatch) -> tuple[dict[str, Any], bytes | None]:
        stats = self.learner.update(batch)
        scoring = {} if stats.dropped else self._scoring_steps()
        report = {
            "version": stats.version,
            "lag": stats.lag,
            "dropped": stats.dropped,
            "seconds": stats.seconds,
            "env_steps": batch.env_steps,
            "agent_steps": batch.agent_steps,
            "losses": {**stats.losses, **scoring},
            "label_replay": len(self.replay),
            "episodes": batch.episodes,
            "worker_id": batch.worker_id,
        }
        return report, (None if stats.dropped else self.learner.weights())

    def weights(self) -> tuple[int, bytes]:
        return self.learner.version, self.learner.weights()

    def save(self, path: str, counters: dict[str, float]) -> str:
        payload = {"learner": self.learner.state_dict(), "counters": dict(counters), "saved_at": time.time()}
        return str(save_checkpoint(payload, path))

    def counters_at_start(self) -> dict[str, float]:
        return self.counters



def rollout_actor(config: RunConfig) -> Any:
    """The Ray actor class of rollout workers, sized by the config."""
    return ray.remote(num_cpus=config.rollout.num_cpus)(RolloutActor)


def learner_actor(config: RunConfig) -> Any:
    return ray.remote(num_cpus=config.cluster.learner_num_cpus, num_gpus=config.cluster.learner_num_gpus)(LearnerActor)


def probe_actor(config: RunConfig) -> Any:
    """Probe actors: the ProbePool restarts dead ones itself, so Ray does not."""
    return probe_actor_class(num_cpus=config.probe.num_cpus, max_restarts=0)


def weight_store_actor() -> Any:
    # The store only moves references: it needs no CPU of its own.
    return ray.remote(num_cpus=0)(WeightStore)

