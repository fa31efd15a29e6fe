"""The training loop in one process, without Ray: rollout workers, the trainer and a probe worker in turn.

The service's classes (:class:`actors.rollout.RolloutWorker`, :class:`learner.trainer.Trainer`,
:class:`actors.probe.ProbeWorker`) run here one after another, like Acme's single-process mode: each
update learns from a batch sampled with the newest weights (no policy lag), and, when the grouping
uses the scoring nets (``auto``) and ``probe.num_workers > 0``, the batch's probe requests are labelled
in-process before the update so the scoring steps after it can use them. Every ``eval_seconds`` of
training (or every ``eval_updates`` updates) the policy is evaluated greedily
(``actors.evaluation.evaluate_policy``, ``limits.eval_episodes`` episodes, fixed seed); evaluation time
is excluded from the training clock. ``benchmarks/bench_learning.py`` and the tests drive it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from actors.evaluation import evaluate_policy
from actors.probe import ProbeWorker
from actors.rollout import RolloutWorker
from actors.run_config import RunConfig, rollout_settings, with_run_config
from env_server.scenarios import Scenario
from common.seeds import Stream, stream_seed
from learner.config import GroupingMode
from learner.policy import Policy
from learner.checkpoint import atomic_write_bytes
from learner.weights_io import policy_bytes
from learner.trainer import Trainer

LOCAL_EVAL_SEED = 12345
"""Seed of every greedy evaluation of the local runner (the published learning curves used it)."""


@dataclass(frozen=True)
class CurvePoint:
    """One greedy evaluation during training."""

    env_steps: int
    """Environment steps (all copies) learned from so far."""
    train_seconds: float
    """Training wall time so far (evaluation excluded)."""
    updates: int
    """Learner updates so far."""
    success_rate: float
    """Greedy success rate over the evaluation episodes."""
    reach_rate: float
    """Greedy mean fraction of boxes delivered."""
    mean_return: float
    """Greedy mean team return."""
    train_success: float
    """Success rate of the (sampled) training episodes finished since the previous point."""
    entropy: float
    """Mean policy entropy of the last update."""


@dataclass(frozen=True)
class Budget:
    """How long the local runner trains and how often it evaluates."""

    minutes: float = 5.0
    """Training wall time (evaluation excluded); ignored when ``updates`` > 0."""
    eval_seconds: float = 20.0
    """Training seconds between evaluations; ignored when ``eval_updates`` > 0."""
    updates: int = 0
    """A budget in learner updates instead of minutes (compares variants on a machine too busy for wall time)."""
    eval_updates: int = 0
    """Updates between evaluations instead of ``eval_seconds``."""


OnEval = Callable[[CurvePoint, int], None]
"""Called with every curve point and the first worker's start-curriculum radius."""


class LocalRunner:
    """The in-process training loop (module docstring)."""

    def __init__(self, config: RunConfig, scenario: Scenario) -> None:
        torch.set_num_threads(config.learner.threads)
        torch.manual_seed(config.seed)
        self.config, self.scenario = config, scenario
        uses_scores = config.grouping.mode is GroupingMode.AUTO and config.probe.num_workers > 0
        probe_fraction = config.probe.request_fraction if uses_scores else 0.0
        # the same worker seeds as the service's rollout actors (actors/ray_actors.py)
        self.workers = [RolloutWorker(i, scenario, rollout_settings(config, stream_seed(config.seed, Stream.ROLLOUT, i),
                                                                    probe_fraction), config.model, config.grouping)
                        for i in range(config.rollout.num_workers)]
        self.trainer = Trainer.build(config.algorithm.value, Policy(config.model, config.grouping, seed=config.seed),
                                     config.learner, config.loss, config.baselines, config.probe.window,
                                     seed=config.seed)
        self.probe = ProbeWorker(scenario, config.probe, layout_seed=config.map_seed,
                                 obs_boxes=config.model.obs_boxes, far_boxes=config.model.far_boxes,
                                 seed=config.seed) if uses_scores else None
        self.env_steps, self.train_seconds, self.entropy = 0, 0.0, float("nan")
        self.last_losses: dict[str, float] = {}
        """The losses of the last update (``learner.update.UpdateStats.losses``)."""
        self._finished: list[np.ndarray] = []
        self._turn = 0

    @property
    def updates(self) -> int:
        return self.trainer.learner.updates

    def step(self) -> None:
        """One batch from the next worker (round robin) with the newest weights, its labels, one update."""
        start = time.perf_counter()
        worker = self.workers[self._turn % len(self.workers)]
        self._turn += 1
        worker.set_weights(self.trainer.weights())
        batch, requests = worker.rollout_with_probes()
        if self.probe is not None:  # the probe's generator is its own: labelling before the update changes nothing
            self.trainer.add_labels(self.probe.compute(request) for request in requests)
        stats = self.trainer.step(batch).stats
        self.train_seconds += time.perf_counter() - start
        self.env_steps += batch.env_steps
        self.last_losses = stats.losses
        self.entropy = stats.losses.get("entropy", float("nan"))
        self._finished.append(batch.episodes.success)

    def evaluate(self) -> CurvePoint:
        """A greedy evaluation now; the training success is over the episodes since the previous one."""
        learner = self.trainer.learner
        played = self.trainer.eval_policy()  # the moving average with learner.ema_decay, else the newest weights
        result = evaluate_policy(played, learner.version, self.scenario, self.config.map_seed,
                                 self.config.limits.eval_episodes, seed=LOCAL_EVAL_SEED)
        learner.policy.train()
        recent = np.concatenate(self._finished) if self._finished else np.zeros(0, bool)
        self._finished.clear()
        return CurvePoint(self.env_steps, self.train_seconds, self.updates, result.success_rate, result.reach_rate,
                          result.mean_return, float(recent.mean()) if recent.size else float("nan"), self.entropy)

    def run(self, budget: Budget, on_eval: OnEval | None = None) -> list[CurvePoint]:
        """Train within ``budget``; the evaluation curve (its first point before any update, its last at the end)."""
        curve: list[CurvePoint] = []

        def evaluate() -> None:
            curve.append(self.evaluate())
            if on_eval is not None:
                on_eval(curve[-1], self.workers[0].curriculum_radius)

        evaluate()
        next_eval = budget.eval_seconds
        while (self.updates < budget.updates) if budget.updates > 0 else (self.train_seconds < budget.minutes * 60.0):
            self.step()
            if budget.eval_updates > 0:
                if self.updates % budget.eval_updates == 0:
                    evaluate()
            elif self.train_seconds >= next_eval:
                evaluate()
                next_eval += budget.eval_seconds
        if curve[-1].updates != self.updates:
            evaluate()
        return curve

    def save_policy(self, path: Path) -> None:
        """The policy's evaluation weights as the service's policy file (safetensors, the run config in its
        metadata, as ``sosmarl train`` writes it)."""
        path.parent.mkdir(parents=True, exist_ok=True)
        learner = self.trainer.learner
        atomic_write_bytes(path, with_run_config(policy_bytes(self.trainer.eval_policy(), learner.version), self.config))
