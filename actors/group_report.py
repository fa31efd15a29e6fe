"""How a policy groups, against the counterfactual truth: ``sosmarl eval``'s grouping report (issue 23).

The policy's groups are one step's ``GroupAssignment``; the truth is the probe's instantaneous related label
(docs/PROBE.md, "Label definitions"): a candidate pair (i, j) is *coupled* at a state when some box that a
deviation of i changes is also changed by a deviation of j, or when a joint deviation of the two at a common
box changes a box that neither changes alone (``actors.probe.ProbeWorker.step_labels``, related > 0). Over
the live steps of the evaluation episodes:

- ``grouped_fraction``: the share of agent-steps in a group of 2 or more;
- recall at horizon h: of the coupled pair-steps (i, j, t), the share whose pair is grouped at some step of
  t - h .. t of the same episode (h = 0: grouped at the coupled step itself);
- precision at horizon h: of the grouped pair-steps (i, j, t), the share whose pair is coupled at some step of
  t .. t + h of the same episode (looking ahead: grouping before the push is the point).

``group_recall`` is the recall at horizon 0 and ``group_precision`` the precision at horizon 10; both at
horizons 0, 5 and 20 are in ``group_horizons``. A rate with nothing to count (no coupled, or no grouped,
pair-step) is None.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["DEFAULT_PRECISION_HORIZON", "REPORT_HORIZONS", "GroupReport", "any_within", "group_rates",
           "grouped_pairs", "pair_index", "pair_position"]

DEFAULT_PRECISION_HORIZON = 10
"""Steps ahead within which a grouped pair must be coupled to count for ``group_precision``."""
REPORT_HORIZONS = (0, 5, 20)
"""The horizons of ``group_horizons``."""


def pair_index(n_agents: int) -> np.ndarray:
    """int64 [P, 2]: every pair (i, j), i < j, of N agents, in lexicographic order (P = N (N - 1) / 2)."""
    i, j = np.triu_indices(n_agents, k=1)
    return np.stack([i, j], axis=1).astype(np.int64)


def pair_position(pairs: np.ndarray, n_agents: int) -> np.ndarray:
    """int64 [K]: the row of each pair int [K, 2] (i < j) in ``pair_index(n_agents)``."""
    i, j = pairs[:, 0].astype(np.int64), pairs[:, 1].astype(np.int64)
    return i * n_agents - i * (i + 1) // 2 + (j - i - 1)


def grouped_pairs(group_id: np.ndarray) -> np.ndarray:
    """bool [E, P]: whether each pair of ``pair_index(N)`` shares a group, from group_id int [E, N]."""
    pairs = pair_index(group_id.shape[1])
    return group_id[:, pairs[:, 0]] == group_id[:, pairs[:, 1]]


def any_within(x: np.ndarray, live: np.ndarray, horizon: int, *, ahead: bool) -> np.ndarray:
    """bool [T, E, P]: whether x bool [T, E, P] holds at some live step of t .. t + horizon (``ahead``) or of
    t - horizon .. t (behind), live bool [T, E] marking each copy's steps of its one episode (a prefix of T)."""
    if horizon < 0:
        raise ValueError(f"horizon must be >= 0, got {horizon}")
    hits = (x & live[..., None]).astype(np.int64)
    steps = hits.shape[0]
    padded = np.concatenate([np.zeros((1, *hits.shape[1:]), np.int64), np.cumsum(hits, axis=0)])  # [T + 1, E, P]
    t = np.arange(steps)
    lo, hi = (t, np.minimum(t + horizon, steps - 1)) if ahead else (np.maximum(t - horizon, 0), t)
    return (padded[hi + 1] - padded[lo]) > 0


def group_rates(coupled: np.ndarray, grouped: np.ndarray, live: np.ndarray, horizon: int) -> tuple[float | None,
                                                                                                 float | None]:
    """(recall, precision) at ``horizon`` (module docstring) from coupled and grouped bool [T, E, P] and
    live bool [T, E]."""
    on = live[..., None]
    truth, chosen = coupled & on, grouped & on
    recall_hits = truth & any_within(grouped, live, horizon, ahead=False)
    precision_hits = chosen & any_within(coupled, live, horizon, ahead=True)
    recall = float(recall_hits.sum() / truth.sum()) if truth.any() else None
    precision = float(precision_hits.sum() / chosen.sum()) if chosen.any() else None
    return recall, precision


class GroupReport:
    """Collects the groups and the truth of every step of E episodes (one per copy), then reports."""

    def __init__(self, mode: str) -> None:
        self.mode = mode
        self._grouped: list[np.ndarray] = []  # per step: bool [E, P]
        self._coupled: list[np.ndarray] = []  # per step: bool [E, P]
        self._live: list[np.ndarray] = []  # per step: bool [E]
        self._agents_grouped = 0
        self._agent_steps = 0

    def record(self, group_id: np.ndarray, coupled: np.ndarray, live: np.ndarray) -> None:
        """One step: group_id int [E, N], coupled bool [E, P] (the truth of each pair), live bool [E]."""
        in_group = (group_id[:, :, None] == group_id[:, None, :]).sum(axis=2) >= 2  # [E, N]: own group's size
        self._agents_grouped += int(in_group[live].sum())
        self._agent_steps += int(live.sum()) * group_id.shape[1]
        self._grouped.append(grouped_pairs(group_id))
        self._coupled.append(np.asarray(coupled, bool))
        self._live.append(np.asarray(live, bool))

    def summary(self, horizons: Sequence[int] = REPORT_HORIZONS) -> dict[str, object]:
        """``grouping``, ``grouped_fraction``, ``group_recall``, ``group_precision`` and ``group_horizons``."""
        if not self._live:
            raise ValueError("no step recorded")
        coupled, grouped, live = np.stack(self._coupled), np.stack(self._grouped), np.stack(self._live)
        recall, _ = group_rates(coupled, grouped, live, 0)
        _, precision = group_rates(coupled, grouped, live, DEFAULT_PRECISION_HORIZON)
        by_horizon = {}
        for h in horizons:
            r, p = group_rates(coupled, grouped, live, h)
            by_horizon[str(h)] = {"recall": r, "precision": p}
        return {
            "grouping": self.mode,
            "grouped_fraction": self._agents_grouped / max(self._agent_steps, 1),
            "group_recall": recall,
            "group_precision": precision,
            "group_horizons": by_horizon,
            "coupled_pair_steps": int((coupled & live[..., None]).sum()),
            "grouped_pair_steps": int((grouped & live[..., None]).sum()),
        }
