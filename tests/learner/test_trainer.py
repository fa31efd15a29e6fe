"""The Trainer: the learner, its scoring replay and the scoring steps after every update (no actors, no Ray)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from learner.baseline_config import BaselineConfig
from learner.config import LossConfig, ModelConfig
from learner.policy import Policy
from learner.score_calibration import precision_recall
from learner.scoring_update import labels_as_batch, predict_scores
from learner.train_config import LearnerConfig
from learner.trainer import Trainer
from learner.update import UpdateStats
from tests.learner.label_batches import HS, make_batch


class _StubLearner:
    """A learner with the service's face whose update only counts (the baselines' path: no scoring nets)."""

    def __init__(self, dropped: bool = False) -> None:
        self.version, self.updates, self.dropped = 0, 0, dropped
        self.policy = None

    def update(self, batch: object) -> UpdateStats:
        if not self.dropped:
            self.version += 1
        return UpdateStats(self.version, 0, self.dropped, 0.0, 4, {"td": 1.0})

    def weights(self) -> bytes:
        return b"w%d" % self.version


def test_labels_fill_the_replay_and_a_learner_without_scoring_nets_takes_no_scoring_steps() -> None:
    trainer = Trainer(_StubLearner(), LearnerConfig(scoring_batch=4), LossConfig(), label_window=4)  # type: ignore[arg-type]
    assert trainer.add_labels([make_batch(np.random.default_rng(0), s=6, p=3, w=4, first_id=0)]) == 6
    result = trainer.step(object())
    assert result.stats.version == 1 and result.losses == {"td": 1.0} and result.scoring_losses == {}


def test_versions_continue_after_the_newest_the_workers_hold() -> None:
    trainer = Trainer(_StubLearner(), LearnerConfig(), LossConfig(), label_window=4)  # type: ignore[arg-type]
    trainer.continue_versions_after(7)
    assert trainer.version == 8 and trainer.weights() == b"w8"
    trainer.continue_versions_after(2)  # never backwards
    assert trainer.version == 8


def test_scoring_steps_train_the_scoring_nets_from_the_replay() -> None:
    torch.manual_seed(0)
    policy = Policy(ModelConfig(scoring_hidden=HS))
    config = LearnerConfig(scoring_batch=8, scoring_steps=2)
    trainer = Trainer.build("sos", policy, config, LossConfig(), BaselineConfig(), label_window=4, seed=3)
    assert trainer.scoring_steps() == {}  # fewer samples than a minibatch
    trainer.add_labels([make_batch(np.random.default_rng(1), s=12, p=6, w=4, first_id=0)])
    losses = trainer.scoring_steps()
    assert {"affect_loss", "related_loss"} <= set(losses) and all(np.isfinite(v) for v in losses.values())


def test_each_reply_is_scored_before_it_is_trained_on_and_the_report_rides_with_the_scoring_losses() -> None:
    torch.manual_seed(0)
    policy = Policy(ModelConfig(scoring_hidden=HS))
    config = LearnerConfig(scoring_batch=8, scoring_steps=1, heldout_pairs=64, tau_target_precision=0.5)
    trainer = Trainer.build("sos", policy, config, LossConfig(), BaselineConfig(), label_window=4, seed=3)
    batch = make_batch(np.random.default_rng(1), s=12, p=6, w=4, first_id=0)
    _, before = predict_scores(policy, labels_as_batch(batch))  # [P, W], with the untrained net
    trainer.add_labels([batch])
    assert len(trainer.heldout) == 24
    losses = trainer.scoring_steps()
    positive = batch.w[batch.w_valid] > 0  # make_batch's labels: the first end's id, so pair 0 is negative
    precision, recall = precision_recall(before[batch.w_valid], positive, policy.grouping_config.tau)
    expected = {"w_heldout_recall": recall, "w_heldout_positive_rate": float(positive.mean())}
    if not np.isnan(precision):
        expected["w_heldout_precision"] = precision
    for name, value in expected.items():
        assert losses[name] == pytest.approx(value, abs=1e-6)
    assert 0.0 <= losses["w_tau_at_precision"] <= 1.0


def test_with_tau_from_heldout_the_policy_acts_with_the_heldout_tau_once_the_ring_is_full() -> None:
    torch.manual_seed(0)
    policy = Policy(ModelConfig(scoring_hidden=HS))
    config = LearnerConfig(scoring_batch=8, scoring_steps=1, heldout_pairs=24, tau_target_precision=0.5,
                           tau_from_heldout=True, tau_min_recall=0.0)
    trainer = Trainer.build("sos", policy, config, LossConfig(), BaselineConfig(), label_window=4, seed=3)
    rng = np.random.default_rng(1)
    trainer.add_labels([make_batch(rng, s=12, p=3, w=4, first_id=0)])  # 12 of the ring's 24 pair-steps
    losses = trainer.scoring_steps()
    assert policy.acting_tau is None and losses["w_tau_applied"] == policy.grouping_config.tau  # not full yet
    trainer.add_labels([make_batch(rng, s=12, p=6, w=4, first_id=100)])
    losses = trainer.scoring_steps()
    best = losses["w_tau_at_precision"]
    expected = best if best > policy.grouping_config.tau else None
    assert policy.acting_tau == expected
    assert losses["w_tau_applied"] == (policy.grouping_config.tau if expected is None else expected)
    # The threshold rides in the learner's state and comes back with it.
    policy.acting_tau = 0.75
    state = trainer.state_dict()
    policy.acting_tau = None
    trainer.load_state_dict(state)
    assert policy.acting_tau == 0.75
