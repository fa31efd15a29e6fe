"""Thin Ray actors around the plain classes (rollout worker, learner, weight store).

``ray.remote`` is applied inside factory functions, never at import, so
importing this module starts nothing and the plain classes stay testable
in-process. The actors hold Ray handles; the plain classes they wrap do not.
"""

from __future__ import annotations

import time
from typing import Any

import ray
import torch

from actors.rollout import RolloutSettings, RolloutWorker
from actors.run_config import RunConfig
from actors.weights import WeightStore
from env_server.scenarios import Scenario
from learner.batch import TrajectoryBatch
from learner.checkpoint import load_checkpoint, save_checkpoint
from learner.policy import Policy
from learner.update import Learner


class RolloutActor:
    """A rollout worker that pulls the newest weights from the store before every batch."""

    def __init__(self, worker_id: int, scenario: Scenario, config: RunConfig, store: Any) -> None:
        settings = RolloutSettings(
            n_envs=config.rollout.envs_per_worker,
            rollout_length=config.rollout.length,
            seed=config.seed * 1000 + worker_id + 1,
            map_seed=config.map_seed,
        )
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
        """The batch (for the learner, by reference) and a small summary (for the driver)."""
        batch = self.rollout()
        info = {"episodes": batch.episodes, "version": batch.policy_version, "env_steps": batch.env_steps}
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
        self.learner = Learner(policy, config.learner, config.loss, seed=config.seed)
        self.counters: dict[str, float] = {}
        if checkpoint is not None:
            payload = load_checkpoint(checkpoint)
            self.learner.load_state_dict(payload["learner"])
            self.counters = dict(payload["counters"])

    def update(self, batch: TrajectoryBatch) -> tuple[dict[str, Any], bytes | None]:
        stats = self.learner.update(batch)
        report = {
            "version": stats.version,
            "lag": stats.lag,
            "dropped": stats.dropped,
            "seconds": stats.seconds,
            "env_steps": batch.env_steps,
            "agent_steps": batch.agent_steps,
            "losses": stats.losses,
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

    def ping(self) -> int:
        return self.learner.version


def rollout_actor(config: RunConfig) -> Any:
    """The Ray actor class of rollout workers, sized by the config."""
    return ray.remote(num_cpus=config.rollout.num_cpus)(RolloutActor)


def learner_actor(config: RunConfig) -> Any:
    return ray.remote(num_cpus=config.cluster.learner_num_cpus, num_gpus=config.cluster.learner_num_gpus)(LearnerActor)


def weight_store_actor() -> Any:
    # The store only moves references: it needs no CPU of its own.
    return ray.remote(num_cpus=0)(WeightStore)

