"""The learner with its scoring replay: one update step as the service and the in-process runner both take it.

A :class:`Trainer` owns the learner of the run's algorithm (``learner.baselines.make_learner``), the
:class:`learner.scoring_update.ScoringReplay` the probe labels go into, and the scoring steps that
follow every update that was not dropped. ``actors.ray_actors.LearnerActor`` wraps one in a Ray actor
and ``actors.local_runner`` drives one in-process: neither repeats this maths. No Ray in here.

The replay is not checkpointed (``state_dict`` holds the learner only): a learner restored from a
checkpoint starts with an empty replay that the probe pool fills again (docs/SERVICE.md, "Faults").
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from common.seeds import Stream, stream_seed
from learner.baseline_config import BaselineConfig
from learner.baselines import AnyLearner, make_learner
from learner.config import LossConfig
from learner.label_batch import LabelBatch
from learner.policy import Policy
from learner.policy_average import PolicyAverage
from learner.score_calibration import HeldOutScores, applied_tau
from learner.scoring_update import ScoringReplay, labels_as_batch, predict_scores, scoring_step
from learner.train_config import LearnerConfig
from learner.update import Learner, UpdateStats

@dataclass(frozen=True)
class StepResult:
    """One :meth:`Trainer.step`: the learner's update and the scoring steps after it."""

    stats: UpdateStats
    """What the learner's update did (dropped batches included)."""
    scoring_losses: dict[str, float] = field(default_factory=dict)
    """Mean scoring losses over the steps taken (empty: none taken)."""

    @property
    def losses(self) -> dict[str, float]:
        return {**self.stats.losses, **self.scoring_losses}


POLICY_AVERAGE_KEY = "policy_average"
"""Key of the moving-average weights in a learner checkpoint's ``learner`` section."""
ACTING_TAU_KEY = "acting_tau"
"""Key of the policy's acting grouping threshold (``learner.tau_from_heldout``; None: grouping.tau) there."""


class Trainer:
    """The learner, its scoring replay and the scoring steps (module docstring)."""

    def __init__(self, learner: AnyLearner, learner_config: LearnerConfig, loss: LossConfig, label_window: int,
                 seed: int = 0) -> None:
        self.learner = learner
        self.config = learner_config
        self.loss = loss
        capacity = learner_config.label_replay_capacity
        self.replay = ScoringReplay(capacity, capacity, label_window)
        self.scoring_rng = np.random.default_rng(stream_seed(seed, Stream.SCORING))
        self.heldout = HeldOutScores(learner_config.heldout_pairs)
        self.average = PolicyAverage(learner.policy, learner_config.ema_decay) if learner_config.ema_decay > 0 else None

    @classmethod
    def build(cls, algorithm: str, policy: Policy, learner_config: LearnerConfig, loss: LossConfig,
              baselines: BaselineConfig, label_window: int, seed: int = 0) -> Trainer:
        """The trainer of ``algorithm`` around ``policy`` (``make_learner`` picks the learner)."""
        learner = make_learner(algorithm, policy, learner_config, loss, baselines, seed=seed)
        return cls(learner, learner_config, loss, label_window, seed=seed)

    @property
    def version(self) -> int:
        return self.learner.version

    def add_labels(self, batches: Iterable[LabelBatch]) -> int:
        """Labelled samples (late ones too) into the scoring replay, each reply's pair-steps first scored by the
        related net as held-out labels (``learner.score_calibration``); returns the replay's size."""
        for label_batch in batches:
            if isinstance(self.learner, Learner) and label_batch.n_pairs and label_batch.w_valid.any():
                _, w = predict_scores(self.learner.policy, labels_as_batch(label_batch))  # [P, W]
                valid = label_batch.w_valid
                self.heldout.add(w[valid], label_batch.w[valid])
            self.replay.add(label_batch)
        return len(self.replay)

    def step(self, batch: object) -> StepResult:
        """The learner's update from ``batch``, then the scoring steps unless the batch was dropped."""
        stats = self.learner.update(batch)  # type: ignore[arg-type]
        if stats.dropped:
            return StepResult(stats, {})
        scoring = self.scoring_steps()
        if self.average is not None:
            self.average.update(self.learner.policy)
        return StepResult(stats, scoring)

    def scoring_steps(self) -> dict[str, float]:
        """``scoring_steps`` MSE steps of the scoring nets on replay minibatches; their mean losses."""
        if not isinstance(self.learner, Learner):  # the baselines have no scoring nets to train
            return {}
        cfg = self.config
        if cfg.scoring_steps == 0 or len(self.replay) < cfg.scoring_batch:
            return {}
        totals: dict[str, float] = {}
        for _ in range(cfg.scoring_steps):
            sample = self.replay.sample(cfg.scoring_batch, cfg.scoring_batch, self.scoring_rng)
            for name, value in scoring_step(self.learner.policy, self.learner.scoring_optimizer, sample,
                                            self.loss).items():
                totals[name] = totals.get(name, 0.0) + value / cfg.scoring_steps
        policy = self.learner.policy
        tau = policy.grouping_config.tau
        report = self.heldout.report(tau, cfg.tau_target_precision)
        if cfg.tau_from_heldout:
            full = len(self.heldout) >= self.heldout.capacity  # a threshold from a few pair-steps would be noise
            policy.acting_tau = applied_tau(report, tau, cfg.tau_min_recall) if full else None
            report["w_tau_applied"] = tau if policy.acting_tau is None else policy.acting_tau
        return {**totals, **report}

    def continue_versions_after(self, version: int) -> None:
        """Number the current weights after ``version``: a learner restored from an older checkpoint must not
        publish versions the workers already hold (the weight store ignores those, the lag would be negative)."""
        self.learner.version = max(self.learner.version, int(version) + 1)

    def weights(self) -> bytes:
        """The newest weights: what the rollout workers act with."""
        return self.learner.weights()

    def eval_weights(self) -> bytes:
        """The weights greedy play is evaluated and shipped with: the moving average when ``learner.ema_decay``
        is on, else the newest ones."""
        return self.weights() if self.average is None else self.average.weights(self.learner.version)

    def eval_policy(self) -> Policy:
        """The policy of :meth:`eval_weights`, in process."""
        return self.learner.policy if self.average is None else self.average.averaged

    def state_dict(self) -> dict[str, object]:
        state = {**self.learner.state_dict(), ACTING_TAU_KEY: getattr(self.learner.policy, "acting_tau", None)}
        if self.average is not None:
            state = {**state, POLICY_AVERAGE_KEY: self.average.state_dict()}
        return state

    def load_state_dict(self, state: dict[str, object]) -> None:
        state = dict(state)
        average = state.pop(POLICY_AVERAGE_KEY, None)
        acting_tau = state.pop(ACTING_TAU_KEY, None)  # absent in checkpoints of before the option
        self.learner.load_state_dict(state)
        if isinstance(self.learner.policy, Policy):
            self.learner.policy.acting_tau = acting_tau  # type: ignore[assignment]
        if self.average is not None:
            # A checkpoint written without the average (older, or the option was off) starts it at the weights.
            self.average.load_state_dict(average if average is not None else self.learner.policy.state_dict())
            self.average.averaged.acting_tau = acting_tau  # type: ignore[assignment]
