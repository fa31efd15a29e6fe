"""The related score against held-out labels: precision, recall, the tau of a target precision (issue 23)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from learner.config import ConfigError
from learner.score_calibration import applied_tau, HeldOutScores, precision_recall, tau_for_precision


def _reference_tau(scores: np.ndarray, positive: np.ndarray, target: float) -> float:
    """Every candidate threshold (0 and each score) tried in turn: the lowest whose precision reaches the target."""
    for tau in sorted({0.0, *scores.tolist()}):
        selected = scores > tau
        if selected.any() and positive[selected].mean() >= target:
            return float(tau)
    return 1.0


def test_precision_and_recall_by_hand() -> None:
    scores = np.array([0.9, 0.8, 0.6, 0.3, 0.1])
    positive = np.array([True, False, True, True, False])
    assert precision_recall(scores, positive, 0.5) == (2 / 3, 2 / 3)
    assert precision_recall(scores, positive, 0.0) == (3 / 5, 1.0)
    precision, recall = precision_recall(scores, positive, 0.95)  # nothing selected
    assert math.isnan(precision) and recall == 0.0
    assert math.isnan(precision_recall(scores, np.zeros(5, bool), 0.5)[1])  # no positive


def test_tau_for_precision_by_hand() -> None:
    scores = np.array([0.9, 0.8, 0.6, 0.3, 0.1])
    positive = np.array([True, False, True, True, False])
    assert tau_for_precision(scores, positive, 1.0) == 0.8  # only the top score is sure
    assert tau_for_precision(scores, positive, 0.75) == 0.1  # top four: 3 of 4
    assert tau_for_precision(scores, positive, 0.6) == 0.0  # all five: 3 of 5
    assert tau_for_precision(scores, np.zeros(5, bool), 0.1) == 1.0  # no threshold reaches it
    assert tau_for_precision(np.zeros(0), np.zeros(0, bool), 0.5) == 1.0


@pytest.mark.parametrize("seed", range(40))
def test_tau_for_precision_matches_the_reference_with_ties_and_zeros(seed: int) -> None:
    rng = np.random.default_rng(seed)
    k = int(rng.integers(1, 60))
    scores = rng.integers(0, 8, size=k) / 7.0  # few distinct values: ties, and exact zeros
    positive = rng.random(k) < scores * 0.8 + 0.05
    target = float(rng.choice([0.0, 0.3, 0.5, 0.6, 0.8, 1.0]))
    assert tau_for_precision(scores, positive, target) == _reference_tau(scores, positive, target)


def test_bad_inputs_are_config_errors() -> None:
    with pytest.raises(ConfigError):
        tau_for_precision(np.zeros(3), np.zeros(3, bool), 1.5)
    with pytest.raises(ConfigError):
        tau_for_precision(np.zeros(3), np.zeros(2, bool), 0.5)
    with pytest.raises(ConfigError):
        HeldOutScores(0)
    with pytest.raises(ConfigError):
        HeldOutScores(4).add(np.zeros(3), np.zeros(2))


def test_the_ring_keeps_the_newest_pair_steps_and_reports_without_nans() -> None:
    held = HeldOutScores(capacity=4)
    assert held.report(0.5, 0.6) == {}
    held.add(np.array([0.9, 0.9, 0.9]), np.array([0.0, 0.0, 0.0]))  # overwritten below
    held.add(np.array([0.8, 0.7, 0.2, 0.1, 0.05]), np.array([1.0, 0.9, 0.0, 0.81, 0.0]))  # the last four stay
    report = held.report(0.5, 0.6)
    assert len(held) == 4
    assert report["w_heldout_precision"] == 1.0 and report["w_heldout_recall"] == 0.5  # 0.7 of {0.7, 0.1}
    assert report["w_heldout_positive_rate"] == 0.5
    assert report["w_tau_at_precision"] == pytest.approx(0.05) and report["w_recall_at_precision"] == 1.0
    nothing = held.report(0.99, 0.6)
    assert "w_heldout_precision" not in nothing and nothing["w_heldout_recall"] == 0.0


def test_the_applied_tau_is_the_heldout_one_only_above_tau_and_with_enough_recall() -> None:
    report = {"w_tau_at_precision": 0.8, "w_recall_at_precision": 0.6}
    assert applied_tau(report, 0.5, 0.5) == 0.8
    assert applied_tau(report, 0.5, 0.7) is None  # keeps too few positives
    assert applied_tau(report, 0.85, 0.5) is None  # never below the configured tau
    assert applied_tau({"w_tau_at_precision": 0.8}, 0.5, 0.5) is None  # a figure missing
    assert applied_tau({}, 0.5, 0.0) is None
