"""actors.labels: each vectorised label function against a slow loop-based reference on random inputs."""

from __future__ import annotations

import numpy as np
import pytest

from actors.labels import (
    StepLabels,
    WindowLabels,
    adjacent_boxes,
    affect_from_deltas,
    at_common_box,
    carry_back,
    effect_union,
    jaccard,
    joint_coupling,
    select_samples,
    window_labels,
)
from learner.config import ConfigError


def random_sets(rng: np.random.Generator, shape: tuple[int, ...], width: int, n_ids: int) -> np.ndarray:
    """int [..., width]: ascending unique ids in 0..n_ids-1, -1 padding, as the effect sweep writes them."""
    out = np.full((*shape, width), -1, dtype=np.int64)
    for index in np.ndindex(*shape):
        ids = np.sort(rng.choice(n_ids, size=rng.integers(0, width + 1), replace=False))
        out[index][: len(ids)] = ids
    return out


def as_set(row: np.ndarray) -> set[int]:
    return {int(v) for v in row if v >= 0}


# ---------------------------------------------------------------------- references


def ref_affect(delta: np.ndarray, threshold: float) -> np.ndarray:
    out = np.zeros(delta.shape[0], dtype=np.float32)
    for i in range(delta.shape[0]):
        best = max(float(delta[i, u]) for u in range(delta.shape[1]))
        out[i] = 1.0 if best > threshold else 0.0
    return out


def ref_carry_back(inst: np.ndarray, gamma: float, valid: np.ndarray) -> np.ndarray:
    """sigma(s_k) = max over later steps t reachable through valid steps of gamma^(t-k) inst[t]."""
    w, n = inst.shape
    out = np.zeros((w, n), dtype=np.float64)
    for i in range(n):
        for k in range(w):
            if not valid[k, i]:
                continue
            best = 0.0
            t = k
            while t < w and valid[t, i]:
                best = max(best, gamma ** (t - k) * inst[t, i])
                t += 1
            out[k, i] = best
    return out


def ref_jaccard(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.zeros(a.shape[0])
    for p in range(a.shape[0]):
        sa, sb = as_set(a[p]), as_set(b[p])
        out[p] = len(sa & sb) / len(sa | sb) if sa | sb else 0.0
    return out


def ref_coupling(joint: np.ndarray, single_a: np.ndarray, single_b: np.ndarray) -> np.ndarray:
    out = np.zeros(joint.shape[0], dtype=bool)
    for p in range(joint.shape[0]):
        for u in range(5):
            for w in range(5):
                if as_set(joint[p, u, w]) - as_set(single_a[p, u]) - as_set(single_b[p, w]):
                    out[p] = True
    return out


def ref_adjacent(agent_pos: np.ndarray, box_pos: np.ndarray, delivered: np.ndarray) -> list[set[int]]:
    """Per agent, the undelivered boxes whose footprint is at Chebyshev distance 1."""
    out = []
    for r, c in agent_pos:
        near = set()
        for b, (br, bc) in enumerate(box_pos):
            if delivered[b]:
                continue
            dist = min(max(abs(r - (br + dr)), abs(c - (bc + dc))) for dr in (0, 1) for dc in (0, 1))
            if dist == 1:
                near.add(b)
        out.append(near)
    return out


def ref_window(steps: list[StepLabels], gamma: float) -> tuple[np.ndarray, dict[tuple[int, int], tuple[list, list]]]:
    """sigma [W, N] and {pair: (w per step, valid per step)} by explicit recursion over dicts."""
    w_len, n = len(steps), steps[0].affect.shape[0]
    sigma = np.zeros((w_len, n))
    for i in range(n):
        carried = 0.0
        for k in range(w_len - 1, -1, -1):
            carried = max(float(steps[k].affect[i]), gamma * carried)
            sigma[k, i] = carried
    per_step = [{(int(i), int(j)): float(r) for (i, j), r in zip(s.pairs, s.related)} for s in steps]
    pairs: dict[tuple[int, int], tuple[list, list]] = {}
    for key in sorted(set().union(*per_step)):
        values, valid = [0.0] * w_len, [False] * w_len
        for k in range(w_len - 1, -1, -1):
            if key not in per_step[k]:
                continue
            valid[k] = True
            later = gamma * values[k + 1] if k + 1 < w_len and valid[k + 1] else 0.0
            values[k] = max(per_step[k][key], later)
        pairs[key] = (values, valid)
    return sigma, pairs


# ---------------------------------------------------------------------- tests


def test_affect_is_one_exactly_above_the_threshold() -> None:
    rng = np.random.default_rng(0)
    delta = np.where(rng.random((200, 5)) < 0.3, rng.choice([0.5, 1.0, np.sqrt(2.0)], size=(200, 5)), 0.0)
    for threshold in (0.0, 0.5, 1.0):
        np.testing.assert_array_equal(affect_from_deltas(delta, threshold), ref_affect(delta, threshold))
    assert affect_from_deltas(np.array([[0.0, 0.5, 0, 0, 0]]), 0.5)[0] == 0.0  # strictly greater


@pytest.mark.parametrize("gamma", [0.0, 0.5, 0.9, 1.0])
def test_carry_back_matches_the_discounted_max_over_the_future(gamma: float) -> None:
    rng = np.random.default_rng(1)
    inst = (rng.random((9, 40)) < 0.2).astype(np.float32) * rng.choice([0.5, 1.0], size=(9, 40))
    valid = rng.random((9, 40)) < 0.8
    np.testing.assert_allclose(carry_back(inst, gamma, valid), ref_carry_back(inst, gamma, valid), atol=1e-6)
    full = np.ones_like(valid)
    np.testing.assert_allclose(carry_back(inst, gamma), ref_carry_back(inst, gamma, full), atol=1e-6)
    with pytest.raises(ConfigError, match="shape"):
        carry_back(inst, gamma, valid[:3])


def test_carry_back_rises_towards_the_labelled_step() -> None:
    out = carry_back(np.array([0, 0, 0, 1, 0], dtype=np.float32)[:, None], 0.9)[:, 0]
    np.testing.assert_allclose(out, [0.729, 0.81, 0.9, 1.0, 0.0], atol=1e-6)


def test_effect_union_and_jaccard_match_set_arithmetic() -> None:
    rng = np.random.default_rng(2)
    single = random_sets(rng, (30, 5), 3, 7)  # [N, 5, K]
    union = effect_union(single)
    for i in range(30):
        expected = set().union(*(as_set(single[i, u]) for u in range(5)))
        assert as_set(union[i]) == expected
        ids = union[i][union[i] >= 0]
        assert list(ids) == sorted(expected) and np.all(union[i][len(ids):] == -1)
    pairs = rng.integers(0, 30, size=(100, 2))
    np.testing.assert_allclose(jaccard(union[pairs[:, 0]], union[pairs[:, 1]]),
                               ref_jaccard(union[pairs[:, 0]], union[pairs[:, 1]]), atol=1e-6)
    assert effect_union(np.full((4, 5, 2), -1)).shape == (4, 1)
    assert np.all(jaccard(np.full((3, 1), -1), np.full((3, 2), -1)) == 0.0)


def test_joint_coupling_matches_the_loop() -> None:
    rng = np.random.default_rng(3)
    single_a = random_sets(rng, (60, 5), 2, 4)
    single_b = random_sets(rng, (60, 5), 2, 4)
    joint = random_sets(rng, (60, 5, 5), 2, 4)
    # about half the pairs: make every joint set the union of its singles (no coupling)
    for p in range(0, 60, 2):
        for u in range(5):
            for w in range(5):
                ids = sorted(as_set(single_a[p, u]) | as_set(single_b[p, w]))[:2]
                joint[p, u, w] = -1
                joint[p, u, w, : len(ids)] = ids
    got = joint_coupling(joint, single_a, single_b)
    np.testing.assert_array_equal(got, ref_coupling(joint, single_a, single_b))
    assert 0 < got.sum() < 60


def test_adjacent_boxes_and_common_box_match_the_geometry() -> None:
    rng = np.random.default_rng(4)
    h, w = 20, 20
    for _ in range(10):
        occupied = np.zeros((h, w), dtype=bool)
        occupied[0, :] = occupied[-1, :] = occupied[:, 0] = occupied[:, -1] = True
        boxes = []
        while len(boxes) < 8:
            r, c = rng.integers(1, h - 2), rng.integers(1, w - 2)
            if not occupied[r : r + 2, c : c + 2].any():
                occupied[r : r + 2, c : c + 2] = True
                boxes.append((r, c))
        free = np.argwhere(~occupied)
        agents = free[rng.choice(len(free), size=30, replace=False)]
        box_pos = np.array(boxes)
        delivered = rng.random(8) < 0.25
        adjacent = adjacent_boxes(agents, box_pos, delivered, (h, w))
        reference = ref_adjacent(agents, box_pos, delivered)
        assert [as_set(row) for row in adjacent] == reference
        pairs = np.array([(i, j) for i in range(30) for j in range(i + 1, 30)])
        expected = [bool(reference[i] & reference[j]) for i, j in pairs]
        np.testing.assert_array_equal(at_common_box(adjacent, pairs), expected)


def test_window_labels_match_the_dict_recursion() -> None:
    rng = np.random.default_rng(5)
    n = 12
    all_pairs = np.array([(i, j) for i in range(n) for j in range(i + 1, n)])
    for gamma in (0.5, 0.9):
        steps = []
        for _ in range(7):
            pick = np.sort(rng.choice(len(all_pairs), size=15, replace=False))
            related = np.where(rng.random(15) < 0.3, rng.choice([0.5, 1.0], size=15), 0.0).astype(np.float32)
            steps.append(StepLabels(affect=(rng.random(n) < 0.2).astype(np.float32), pairs=all_pairs[pick],
                                    related=related))
        labels = window_labels(steps, gamma)
        sigma, pairs = ref_window(steps, gamma)
        np.testing.assert_allclose(labels.sigma, sigma, atol=1e-6)
        assert [tuple(p) for p in labels.pairs.tolist()] == list(pairs)
        for row, key in enumerate(pairs):
            np.testing.assert_allclose(labels.w[row], pairs[key][0], atol=1e-6)
            np.testing.assert_array_equal(labels.w_valid[row], pairs[key][1])
    with pytest.raises(ConfigError):
        window_labels([], 0.9)


def test_select_samples_keeps_every_labelled_agent_and_balances_pairs() -> None:
    rng = np.random.default_rng(6)
    n, w = 40, 6
    sigma = np.zeros((w, n), dtype=np.float32)
    sigma[2, [3, 17]] = 1.0
    pairs = np.array([(i, i + 1) for i in range(n - 1)])
    w_lab = np.zeros((n - 1, w), dtype=np.float32)
    w_lab[[20, 30], 1] = 0.9  # pairs (20, 21) and (30, 31): their agents must be kept
    labels = WindowLabels(sigma=sigma, pairs=pairs, w=w_lab, w_valid=np.ones((n - 1, w), dtype=bool))
    agents, rows, local = select_samples(labels, max_agents=10, min_negatives=1, rng=rng)
    assert {3, 17, 20, 21, 30, 31} <= set(agents.tolist()) and len(agents) == 10
    assert list(agents) == sorted(set(agents.tolist()))
    assert set(rows[:2].tolist()) == {20, 30} and np.all(w_lab[rows[2:]].max(axis=1) == 0)
    n_neg_available = sum(1 for r in range(n - 1)
                          if w_lab[r].max() == 0 and pairs[r, 0] in agents and pairs[r, 1] in agents)
    assert len(rows) - 2 == min(2, n_neg_available)
    np.testing.assert_array_equal(agents[local], pairs[rows])
    # more labelled agents than the cap: all are kept, no top-up
    sigma[0, :25] = 1.0
    agents, _, _ = select_samples(labels, max_agents=10, min_negatives=0, rng=rng)
    assert set(range(25)) | {30, 31} == set(agents.tolist())
    # the same generator state gives the same samples
    first = select_samples(labels, 30, 3, np.random.default_rng(9))
    second = select_samples(labels, 30, 3, np.random.default_rng(9))
    for a, b in zip(first, second):
        np.testing.assert_array_equal(a, b)
