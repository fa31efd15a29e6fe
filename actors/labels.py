"""Affect and related labels from counterfactual effects: pure numpy functions (DESIGN.md 3.3, docs/PROBE.md).

Per window step k (instantaneous), with delta_i(u') and effect sets E_i(u')
from one ``core.counterfactual_sweep`` (``env_server.branching``):

- affect_inst[k, i] = 1 if max_u' delta_i(u') > threshold else 0;
- E_i = union over u' of E_i(u'); related_single(i, j) = |E_i & E_j| / |E_i | E_j| (0 if the union is empty);
- coupled(i, j) = 1 for a pair at a common box when some joint deviation (u_i', u_j')
  changes a box that neither u_i' alone nor u_j' alone changes;
- related_inst[k, (i, j)] = max(related_single, coupled) for candidate pairs (neighbours).

Along the window, backwards (carry-back): label[k] = max(inst[k], gamma * label[k + 1]);
a pair carries only from a step where it is a candidate pair too; the last step
keeps its instantaneous label (the window truncates the future).

Every function is vectorised over agents / pairs (loops run over the window
and over the 5 or 25 deviations only); ``tests/actors/test_labels.py`` holds a
loop-based reference for each.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from learner.config import ConfigError

__all__ = [
    "StepLabels",
    "WindowLabels",
    "adjacent_boxes",
    "affect_from_deltas",
    "at_common_box",
    "carry_back",
    "effect_union",
    "jaccard",
    "joint_coupling",
    "select_samples",
    "window_labels",
]

_NEIGHBOURS = np.array([(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if (dr, dc) != (0, 0)])  # [8, 2]


def affect_from_deltas(delta: np.ndarray, threshold: float) -> np.ndarray:
    """float32 [...]: 1 where max over the last axis (the 5 alternatives) of delta [..., 5] exceeds threshold."""
    return (np.asarray(delta).max(axis=-1) > threshold).astype(np.float32)


def carry_back(inst: np.ndarray, gamma: float, valid: np.ndarray | None = None) -> np.ndarray:
    """Backward max-recursion along axis 0 (time): out[k] = max(inst[k], gamma * out[k + 1]).

    inst float [W, ...]; valid bool [W, ...] (None = all True): out is 0 where
    not valid, and out[k + 1] carries into out[k] only where both are valid.
    """
    inst = np.asarray(inst, dtype=np.float32)
    valid = np.ones(inst.shape, dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    if valid.shape != inst.shape:
        raise ConfigError(f"carry_back: valid has shape {valid.shape}, inst {inst.shape}")
    out = np.zeros_like(inst)
    if inst.shape[0] == 0:
        return out
    out[-1] = np.where(valid[-1], inst[-1], 0.0)
    for k in range(inst.shape[0] - 2, -1, -1):
        carried = np.where(valid[k + 1], np.float32(gamma) * out[k + 1], 0.0)
        out[k] = np.where(valid[k], np.maximum(inst[k], carried), 0.0)
    return out


def effect_union(effects: np.ndarray) -> np.ndarray:
    """int64 [..., L]: the union over the alternatives of effect sets [..., 5, K] (ids ascending, -1 padding)."""
    arr = np.asarray(effects, dtype=np.int64)
    flat = arr.reshape(*arr.shape[:-2], -1)  # [..., 5K]
    big = np.iinfo(np.int64).max
    keyed = np.sort(np.where(flat >= 0, flat, big), axis=-1)
    repeat = np.zeros(keyed.shape, dtype=bool)
    repeat[..., 1:] = keyed[..., 1:] == keyed[..., :-1]
    keyed = np.sort(np.where(repeat, big, keyed), axis=-1)
    width = max(1, int((keyed != big).sum(axis=-1).max(initial=0)))
    keyed = keyed[..., :width]
    return np.where(keyed == big, -1, keyed)


def jaccard(sets_a: np.ndarray, sets_b: np.ndarray) -> np.ndarray:
    """float32 [P]: |A & B| / |A | B| (0 when both are empty) of id sets [P, L] and [P, L'] (unique ids, -1 padding)."""
    a = np.asarray(sets_a)
    b = np.asarray(sets_b)
    inter = ((a[:, :, None] == b[:, None, :]) & (a[:, :, None] >= 0)).sum(axis=(1, 2))
    union = (a >= 0).sum(axis=1) + (b >= 0).sum(axis=1) - inter
    return np.where(union > 0, inter / np.maximum(union, 1), 0.0).astype(np.float32)


def joint_coupling(joint: np.ndarray, single_a: np.ndarray, single_b: np.ndarray) -> np.ndarray:
    """bool [P]: some joint deviation (u, w) changes a box that neither u alone nor w alone changes.

    joint int [P, 5, 5, K] (effect sets of (u_a := u, u_b := w)), single_a and
    single_b int [P, 5, K'] (the two agents' single-deviation sets), -1 padding.
    """
    joint = np.asarray(joint)[..., :, None]  # [P, 5, 5, K, 1]
    in_a = (joint == np.asarray(single_a)[:, :, None, None, :]).any(-1)  # [P, 5, 5, K]
    in_b = (joint == np.asarray(single_b)[:, None, :, None, :]).any(-1)
    new = (joint[..., 0] >= 0) & ~in_a & ~in_b
    return new.reshape(new.shape[0], -1).any(axis=1)


def adjacent_boxes(
    agent_pos: np.ndarray, box_pos: np.ndarray, delivered: np.ndarray, shape: tuple[int, int]
) -> np.ndarray:
    """int64 [N, 8]: for each agent, the undelivered box (or -1) covering each of its 8 neighbour cells.

    An agent is adjacent to a box (Chebyshev distance 1 from its footprint)
    exactly when the box covers one of its neighbour cells. agent_pos int [N, 2],
    box_pos int [M, 2], delivered bool [M], shape (H, W) of the map (agents sit
    inside the border wall, so every neighbour cell lies in the map).
    """
    ids = np.full(shape, -1, dtype=np.int64)  # [H, W]
    live = np.flatnonzero(~np.asarray(delivered))
    anchors = np.asarray(box_pos, dtype=np.int64)[live]
    for dr in (0, 1):
        for dc in (0, 1):
            ids[anchors[:, 0] + dr, anchors[:, 1] + dc] = live
    cells = np.asarray(agent_pos, dtype=np.int64)[:, None, :] + _NEIGHBOURS[None]  # [N, 8, 2]
    return ids[cells[..., 0], cells[..., 1]]


def at_common_box(adjacent: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """bool [P]: both agents of each pair (int [P, 2]) are adjacent to one same box (adjacent int [N, 8])."""
    a = adjacent[pairs[:, 0]][:, :, None]  # [P, 8, 1]
    b = adjacent[pairs[:, 1]][:, None, :]  # [P, 1, 8]
    return ((a == b) & (a >= 0)).any(axis=(1, 2))


@dataclass(frozen=True)
class StepLabels:
    """Instantaneous labels of one window step."""

    affect: np.ndarray
    """float32 [N]: affect_inst of every agent."""
    pairs: np.ndarray
    """int64 [P, 2]: candidate pairs (i < j, neighbours at distance < v)."""
    related: np.ndarray
    """float32 [P]: related_inst of each candidate pair."""


@dataclass(frozen=True)
class WindowLabels:
    """Carried-back labels of a window, for every agent and every pair that is a candidate at some step."""

    sigma: np.ndarray
    """float32 [W, N]: carried-back affect of every agent."""
    pairs: np.ndarray
    """int64 [Q, 2]: every pair that is a candidate at some window step, sorted."""
    w: np.ndarray
    """float32 [Q, W]: carried-back related label (0 where not valid)."""
    w_valid: np.ndarray
    """bool [Q, W]: the pair is a candidate pair at that step."""


def window_labels(steps: Sequence[StepLabels], gamma: float) -> WindowLabels:
    """Carry the instantaneous labels of W steps back along the window (module docstring)."""
    if not steps:
        raise ConfigError("window_labels needs at least one step")
    n = steps[0].affect.shape[0]
    sigma = carry_back(np.stack([s.affect for s in steps]), gamma)  # [W, N]
    keys = [s.pairs[:, 0] * n + s.pairs[:, 1] for s in steps]
    union = np.unique(np.concatenate(keys)) if keys else np.zeros(0, np.int64)  # [Q]
    inst = np.zeros((len(steps), union.shape[0]), dtype=np.float32)  # [W, Q]
    valid = np.zeros(inst.shape, dtype=bool)
    for k, (s, key) in enumerate(zip(steps, keys)):
        rows = np.searchsorted(union, key)
        inst[k, rows] = s.related
        valid[k, rows] = True
    w = carry_back(inst, gamma, valid)
    pairs = np.stack([union // n, union % n], axis=1).astype(np.int64)
    return WindowLabels(sigma=sigma, pairs=pairs, w=np.ascontiguousarray(w.T), w_valid=np.ascontiguousarray(valid.T))


def select_samples(
    labels: WindowLabels, max_agents: int, min_negatives: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which agents and pairs of a window become samples.

    Agents: every agent with a nonzero affect label at some step or in a pair
    with a nonzero related label, topped up with agents drawn uniformly up to
    ``max_agents``. Pairs (both ends selected): every positive pair, plus
    negatives (related 0 at every step) drawn uniformly, as many as positives
    and at least ``min_negatives`` when available.

    Returns agent ids int64 [S] ascending, pair rows int64 [P] into
    ``labels.pairs`` (positives first) and the pairs as indices into the
    agent ids int64 [P, 2].
    """
    n = labels.sigma.shape[1]
    positive_pair = labels.w.max(axis=1, initial=0.0) > 0  # [Q]
    must = np.zeros(n, dtype=bool)
    must[labels.sigma.max(axis=0, initial=0.0) > 0] = True
    must[labels.pairs[positive_pair].reshape(-1)] = True
    chosen = must.copy()
    room = max_agents - int(must.sum())
    if room > 0:
        others = np.flatnonzero(~must)
        chosen[rng.choice(others, size=min(room, others.shape[0]), replace=False)] = True
    agents = np.flatnonzero(chosen).astype(np.int64)
    both = chosen[labels.pairs[:, 0]] & chosen[labels.pairs[:, 1]] if labels.pairs.size else np.zeros(0, bool)
    pos_rows = np.flatnonzero(positive_pair & both)
    neg_rows = np.flatnonzero(~positive_pair & both)
    n_neg = min(neg_rows.shape[0], max(pos_rows.shape[0], min_negatives))
    rows = np.concatenate([pos_rows, rng.choice(neg_rows, size=n_neg, replace=False)]).astype(np.int64)
    local = np.searchsorted(agents, labels.pairs[rows]).astype(np.int64).reshape(-1, 2)
    return agents, rows, local
