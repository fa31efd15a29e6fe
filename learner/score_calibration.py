"""The related score against held-out labels: its precision and recall at tau, and the tau of a target precision.

Issue 23 asks for tau to be chosen for a target precision on held-out labels, and reported. The labels a
probe reply brings are held out until they are trained on: the trainer scores every new reply's pair-steps
with the current related net *before* it adds the reply to the scoring replay (``learner.trainer``), and
keeps the last few thousand (prediction, label) pairs in a :class:`HeldOutScores` ring. A pair-step is
positive when its carried-back label is above 0: the pair is coupled at that step or within the probe's
look-ahead (docs/PROBE.md), which is what a grouping that forms before the push must predict.

The fast functions sort once; the tests hold a slow reference that tries every threshold.
"""

from __future__ import annotations

import math

import numpy as np

from learner.config import ConfigError

__all__ = ["HeldOutScores", "applied_tau", "precision_recall", "tau_for_precision"]


def precision_recall(scores: np.ndarray, positive: np.ndarray, tau: float) -> tuple[float, float]:
    """(precision, recall) of the rule ``score > tau`` over pair-steps (scores float [K], positive bool [K]).

    Precision is NaN when nothing is selected, recall NaN when there is no positive.
    """
    selected = scores > tau
    hits = float(np.count_nonzero(selected & positive))
    n_selected, n_positive = int(np.count_nonzero(selected)), int(np.count_nonzero(positive))
    precision = hits / n_selected if n_selected else math.nan
    recall = hits / n_positive if n_positive else math.nan
    return precision, recall


def tau_for_precision(scores: np.ndarray, positive: np.ndarray, target: float) -> float:
    """The lowest threshold whose rule ``score > tau`` has precision >= ``target`` (the highest recall there is at
    that precision, recall falling as tau grows), among 0 and the scores themselves; 1.0 (select nothing, for
    scores in [0, 1]) when no threshold reaches the target or there is no pair-step.

    scores float [K], positive bool [K].
    """
    if not 0.0 <= target <= 1.0:
        raise ConfigError(f"the target precision must be in [0, 1], got {target}")
    if scores.shape != positive.shape or scores.ndim != 1:
        raise ConfigError(f"scores and labels must be [K] alike, got {scores.shape} and {positive.shape}")
    order = np.argsort(-scores, kind="stable")
    s, p = scores[order], positive[order].astype(np.float64)  # [K], descending scores
    if s.size == 0:
        return 1.0
    # Cuts fall between blocks of equal scores: selecting the top j blocks is the rule score > u_{j+1}.
    block_end = np.flatnonzero(np.append(s[1:] != s[:-1], True))  # [U] index of each block's last element
    hits = np.cumsum(p)[block_end]  # [U] positives selected with blocks 1..j
    precision = hits / (block_end + 1)
    tau = np.append(s[block_end[1:]], 0.0)  # [U] the threshold that selects blocks 1..j
    # tau = 0 selects every score above 0: when the lowest block is 0 itself, that block stays out.
    if s[-1] <= 0.0:
        precision, tau = precision[:-1], tau[:-1]
    good = np.flatnonzero(precision >= target)
    return float(tau[good[-1]]) if good.size else 1.0


def applied_tau(report: dict[str, float], tau: float, min_recall: float) -> float | None:
    """The grouping threshold to act with (``learner.tau_from_heldout``) from a :meth:`HeldOutScores.report`: its
    ``w_tau_at_precision`` when that is above the configured ``tau`` and keeps at least ``min_recall`` of the
    held-out positives (``w_recall_at_precision``); None (act with ``tau``) otherwise, or when either figure is
    missing. Never below ``tau``: the rule only makes the grouping more precise than configured."""
    best, recall = report.get("w_tau_at_precision"), report.get("w_recall_at_precision")
    if best is None or recall is None or best <= tau or recall < min_recall:
        return None
    return float(best)


class HeldOutScores:
    """The last ``capacity`` held-out pair-steps: the related net's prediction before training, and the label."""

    def __init__(self, capacity: int = 4096) -> None:
        if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 1:
            raise ConfigError(f"the held-out capacity must be an integer >= 1, got {capacity!r}")
        self.capacity = capacity
        self._scores = np.zeros(capacity, np.float32)
        self._positive = np.zeros(capacity, np.bool_)
        self._added = 0

    def __len__(self) -> int:
        return min(self._added, self.capacity)

    def add(self, scores: np.ndarray, labels: np.ndarray) -> None:
        """Pair-steps scored before training: predictions float [K] and their carried-back labels float [K]."""
        scores, labels = np.asarray(scores, np.float32).reshape(-1), np.asarray(labels, np.float32).reshape(-1)
        if scores.shape != labels.shape:
            raise ConfigError(f"{scores.shape[0]} predictions for {labels.shape[0]} labels")
        if scores.size > self.capacity:
            scores, labels = scores[-self.capacity :], labels[-self.capacity :]
        slots = (self._added + np.arange(scores.size)) % self.capacity
        self._scores[slots] = scores
        self._positive[slots] = labels > 0.0
        self._added += scores.size

    def report(self, tau: float, target: float) -> dict[str, float]:
        """The metrics of the stored pair-steps: precision and recall at ``tau``, the base rate of positives, and
        the tau of precision ``target`` with the recall it keeps (empty before the first pair-step; a figure that
        is undefined, such as the precision of a rule that selects nothing, is left out rather than NaN, which
        the metrics' JSON lines and the run store would not carry)."""
        n = len(self)
        if n == 0:
            return {}
        scores, positive = self._scores[:n], self._positive[:n]
        precision, recall = precision_recall(scores, positive, tau)
        best = tau_for_precision(scores, positive, target)
        figures = {
            "w_heldout_precision": precision,
            "w_heldout_recall": recall,
            "w_heldout_positive_rate": float(positive.mean()),
            "w_tau_at_precision": best,
            "w_recall_at_precision": precision_recall(scores, positive, best)[1],
        }
        return {name: value for name, value in figures.items() if not math.isnan(value)}
