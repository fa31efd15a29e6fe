"""Self-organised grouping: neighbour candidates, capped union-find, labels, decision order, modes."""

from __future__ import annotations

import numpy as np
import pytest

from learner.config import ConfigError, DecisionOrder, GroupingConfig, GroupingMode
from learner.grouping import (
    GroupAssignment,
    build_group_index,
    capped_components,
    group_agents,
    group_ages,
    kept_scores,
    neighbour_pairs,
    random_group_copies,
    random_scores,
    randomised_scores,
)


def brute_force_pairs(pos: np.ndarray, v: float) -> list[tuple[int, int]]:
    """All n^2 pairs of each env copy, by the full distance matrix."""
    n_envs, n = pos.shape[:2]
    out = []
    for e in range(n_envs):
        p = pos[e].astype(np.int64)
        d2 = ((p[:, None, :] - p[None, :, :]) ** 2).sum(-1)
        i, j = np.nonzero(np.triu(d2 < v * v, k=1))
        out.extend(zip((e * n + i).tolist(), (e * n + j).tolist()))
    return sorted(out)


def reference_capped_roots(n: int, pairs: np.ndarray, w: np.ndarray, tau: float, cap: int) -> list[frozenset[int]]:
    """Slow Kruskal with a cap: plain sets, edges sorted by (-w, i, j)."""
    groups = {i: frozenset([i]) for i in range(n)}
    edges = sorted((-float(w[p]), int(pairs[p, 0]), int(pairs[p, 1])) for p in range(len(w)) if w[p] > tau)
    for _, i, j in edges:
        if groups[i] is groups[j] or groups[i] == groups[j]:
            continue
        merged = groups[i] | groups[j]
        if len(merged) > cap:
            continue
        for member in merged:
            groups[member] = merged
    return sorted(set(groups.values()), key=min)


def components_of(roots: np.ndarray) -> list[frozenset[int]]:
    members: dict[int, set[int]] = {}
    for agent, root in enumerate(roots):
        members.setdefault(int(root), set()).add(agent)
    return sorted((frozenset(m) for m in members.values()), key=min)


@pytest.mark.parametrize("v", [1.0, 1.5, 3.0, 4.2])
def test_neighbour_pairs_match_brute_force(v: float) -> None:
    rng = np.random.default_rng(int(v * 10))
    pos = rng.integers(0, 25, size=(3, 60, 2))
    pairs = neighbour_pairs(pos, v)
    assert [tuple(p) for p in pairs] == brute_force_pairs(pos, v)


def test_neighbour_pairs_sparse_large_map_and_duplicates() -> None:
    # Far-apart clusters on a big map stress the hash table (many buckets, collisions);
    # stacked agents (same cell) are at distance 0.
    rng = np.random.default_rng(1)
    centres = rng.integers(0, 3000, size=(40, 2))
    pos = (centres[rng.integers(0, 40, size=500)] + rng.integers(0, 4, size=(500, 2)))[None]
    pos[0, 1] = pos[0, 0]
    pairs = neighbour_pairs(pos, 2.5)
    assert [tuple(p) for p in pairs] == brute_force_pairs(pos, 2.5)
    assert (0, 1) in {tuple(p) for p in pairs}


def test_neighbour_pairs_at_1000_agents_never_cross_envs() -> None:
    rng = np.random.default_rng(2)
    pos = rng.integers(0, 90, size=(2, 1000, 2))
    pairs = neighbour_pairs(pos, 3.0)
    assert np.all(pairs[:, 0] // 1000 == pairs[:, 1] // 1000)
    assert np.all(pairs[:, 0] < pairs[:, 1])
    assert [tuple(p) for p in pairs] == brute_force_pairs(pos, 3.0)


def test_neighbour_pairs_bad_input() -> None:
    with pytest.raises(ConfigError, match=r"\[E, N, 2\]"):
        neighbour_pairs(np.zeros((4, 2)), 3.0)
    with pytest.raises(ConfigError, match="distance"):
        neighbour_pairs(np.zeros((1, 4, 2)), 0.0)


def test_hand_made_scores_without_cap_give_connected_components() -> None:
    # 0-1-2 chain, 3-4 pair, 5 alone (its only edge is below tau), 6-7 edge exactly at tau (not an edge).
    pairs = np.array([[0, 1], [1, 2], [3, 4], [4, 5], [6, 7]])
    w = np.array([0.9, 0.6, 0.7, 0.2, 0.5])
    roots = capped_components(8, pairs, w, tau=0.5, cap=8)
    groups = components_of(roots)
    assert groups == [frozenset({0, 1, 2}), frozenset({3, 4}), frozenset({5}), frozenset({6}), frozenset({7})]


def test_cap_cuts_the_weakest_edges() -> None:
    # Path 0-1-2-3-4-5 with a weak middle edge: cap 3 keeps the two strong triples.
    pairs = np.array([[0, 1], [1, 2], [2, 3], [3, 4], [4, 5]])
    w = np.array([0.9, 0.8, 0.55, 0.85, 0.95])
    groups = components_of(capped_components(6, pairs, w, tau=0.5, cap=3))
    assert groups == [frozenset({0, 1, 2}), frozenset({3, 4, 5})]
    # Cap 4: the middle edge is weakest, so 2-3 is cut again (each side already has 3).
    assert components_of(capped_components(6, pairs, w, tau=0.5, cap=4)) == groups
    # A star whose hub has 5 leaves: the 3 strongest (4: 0.95, 2: 0.9, 5: 0.8) join under cap 4.
    star = np.array([[0, 1], [0, 2], [0, 3], [0, 4], [0, 5]])
    ws = np.array([0.6, 0.9, 0.7, 0.95, 0.8])
    assert components_of(capped_components(6, star, ws, tau=0.5, cap=4))[0] == frozenset({0, 2, 4, 5})


def test_cap_ties_break_by_pair_ids() -> None:
    pairs = np.array([[1, 2], [0, 1]])
    w = np.array([0.7, 0.7])
    # Equal w: (0, 1) comes first, so with cap 2 the group is {0, 1}.
    assert components_of(capped_components(3, pairs, w, tau=0.5, cap=2))[0] == frozenset({0, 1})


@pytest.mark.parametrize("seed", range(5))
def test_capped_components_match_slow_reference(seed: int) -> None:
    rng = np.random.default_rng(seed)
    pos = rng.integers(0, 12, size=(1, 80, 2))
    pairs = neighbour_pairs(pos, 3.0)
    w = rng.random(len(pairs)).round(2)  # many ties
    cap = int(rng.integers(1, 6))
    roots = capped_components(80, pairs, w, tau=0.3, cap=cap)
    assert components_of(roots) == reference_capped_roots(80, pairs, w, 0.3, cap)
    assert max(len(g) for g in components_of(roots)) <= cap


@pytest.mark.parametrize("seed", range(4))
def test_group_agents_matches_slow_reference(seed: int) -> None:
    rng = np.random.default_rng(10 + seed)
    n_envs, n = 3, 25
    pos = rng.integers(0, 9, size=(n_envs, n, 2))
    pairs = neighbour_pairs(pos, 2.5)
    w = rng.random(len(pairs)).round(1)
    sigma = rng.random((n_envs, n)).round(1).astype(np.float32)  # ties in sigma too
    config = GroupingConfig(mode=GroupingMode.AUTO, tau=0.4, max_group_size=3)
    groups = group_agents(config, pos, sigma, pairs, w)
    components = reference_capped_roots(n_envs * n, pairs, w, 0.4, 3)
    for e in range(n_envs):
        mine = [g for g in components if min(g) // n == e]  # sorted by smallest member
        for label, members in enumerate(mine):
            ids = sorted(b - e * n for b in members)
            assert all(groups.group_id[e, i] == label for i in ids)
            ranked = sorted(ids, key=lambda i: (-float(sigma[e, i]), i))
            assert [int(groups.order[e, i]) for i in ranked] == list(range(len(ids)))


def _single_env(pos: list[tuple[int, int]]) -> np.ndarray:
    return np.array([pos], dtype=np.int16)


def test_auto_mode_labels_and_decision_order() -> None:
    pos = _single_env([(0, 0), (0, 1), (5, 5), (0, 2), (5, 6)])
    pairs = neighbour_pairs(pos, 1.5)
    assert [tuple(p) for p in pairs] == [(0, 1), (1, 3), (2, 4)]
    w = np.array([0.9, 0.9, 0.9])
    sigma = np.array([[0.2, 0.7, 0.4, 0.7, 0.1]], dtype=np.float32)
    groups = group_agents(GroupingConfig(mode=GroupingMode.AUTO, tau=0.5), pos, sigma, pairs, w)
    assert groups.group_id.tolist() == [[0, 0, 1, 0, 1]]  # numbered by smallest member id
    # Group 0 = {0, 1, 3}: sigma 0.7 (agent 1) and 0.7 (agent 3) tie -> agent 1 leads; agent 0 last.
    assert groups.order.tolist() == [[2, 0, 0, 1, 1]]
    assert groups.n_groups.tolist() == [2]
    np.testing.assert_array_equal(groups.sigma, sigma)


def test_kept_pairs_stay_edges_within_the_margin() -> None:
    pos = _single_env([(0, 0), (0, 1), (5, 5), (0, 2), (5, 6)])
    pairs = neighbour_pairs(pos, 1.5)  # (0, 1), (1, 3), (2, 4)
    w = np.array([0.45, 0.45, 0.45], np.float32)  # all just under tau = 0.5
    previous = np.array([1, 1, 2, 3, 0])  # 0 and 1 were grouped; 1 and 3 were not; agent 4 had no group yet
    kept = kept_scores(pairs, w, previous, 0.1)
    np.testing.assert_allclose(kept, [0.55, 0.45, 0.45])
    config = GroupingConfig(mode=GroupingMode.AUTO, tau=0.5)
    sigma = np.zeros((1, 5), np.float32)
    assert group_agents(config, pos, sigma, pairs, kept).group_id.tolist() == [[0, 0, 1, 2, 3]]
    assert group_agents(config, pos, sigma, pairs, w).group_id.tolist() == [[0, 1, 2, 3, 4]]
    # Slow reference: the margin goes exactly to the pairs whose two ends share a previous group id > 0.
    rng = np.random.default_rng(0)
    pairs = rng.integers(0, 12, (40, 2))
    previous, w = rng.integers(0, 4, 12), rng.random(40).astype(np.float32)
    expected = [w[p] + (0.2 if previous[a] == previous[b] and previous[a] > 0 else 0.0) for p, (a, b) in enumerate(pairs)]
    np.testing.assert_allclose(kept_scores(pairs, w, previous, 0.2), expected, rtol=1e-6)


def test_young_kept_pairs_are_held_whatever_their_score() -> None:
    pairs = np.array([[0, 1], [2, 3], [4, 5], [6, 7]])
    w = np.array([0.05, 0.05, 0.9, 0.05], np.float32)
    previous = np.array([1, 1, 2, 2, 3, 3, 0, 0])  # three kept pairs; the last had no group
    age = np.array([1, 2, 3, 5, 1, 1, 0, 0])
    held = kept_scores(pairs, w, previous, 0.0, age, lifetime=3)
    np.testing.assert_allclose(held, [2.05, 0.05, 2.9, 0.05], rtol=1e-6)  # (2, 3) has held 3 steps: free again
    np.testing.assert_allclose(kept_scores(pairs, w, previous, 0.0, age, lifetime=0), w)
    # Slow reference on random inputs, with a margin as well.
    rng = np.random.default_rng(1)
    pairs = rng.integers(0, 12, (60, 2))
    previous, age, w = rng.integers(0, 4, 12), rng.integers(0, 6, 12), rng.random(60).astype(np.float32)
    expected = []
    for p, (a, b) in enumerate(pairs):
        same = previous[a] == previous[b] and previous[a] > 0
        expected.append(w[p] + (0.1 if same else 0.0) + (2.0 if same and min(age[a], age[b]) < 4 else 0.0))
    np.testing.assert_allclose(kept_scores(pairs, w, previous, 0.1, age, lifetime=4), expected, rtol=1e-6)


def test_group_ages_count_the_steps_in_a_group_without_a_break() -> None:
    group_id = np.array([[0, 0, 2, 3], [0, 1, 1, 1]])
    previous = np.array([[4, 0, 7, 1], [2, 0, 3, 9]])
    np.testing.assert_array_equal(group_ages(group_id, previous), [[5, 1, 0, 0], [0, 1, 4, 10]])
    rng = np.random.default_rng(2)
    group_id, previous = rng.integers(0, 6, (5, 6)), rng.integers(0, 9, (5, 6))
    expected = [[previous[e, i] + 1 if (group_id[e] == group_id[e, i]).sum() >= 2 else 0 for i in range(6)]
                for e in range(5)]
    np.testing.assert_array_equal(group_ages(group_id, previous), expected)


def test_none_and_single_modes() -> None:
    rng = np.random.default_rng(3)
    pos = rng.integers(0, 10, size=(2, 7, 2))
    sigma = rng.random((2, 7)).astype(np.float32)
    none = group_agents(GroupingConfig(mode=GroupingMode.NONE), pos, sigma)
    assert none.group_id.tolist() == [list(range(7))] * 2
    assert np.all(none.order == 0)
    single = group_agents(GroupingConfig(mode=GroupingMode.SINGLE, max_group_size=2), pos, sigma)
    assert np.all(single.group_id == 0)  # single ignores the cap
    for e in range(2):
        expected = np.argsort(-sigma[e], kind="stable")
        assert np.argsort(single.order[e]).tolist() == expected.tolist()


@pytest.mark.parametrize("mode", [GroupingMode.SINGLE, GroupingMode.AUTO, GroupingMode.RANDOM])
def test_the_index_order_is_stable_whatever_sigma_says(mode: GroupingMode) -> None:
    # An untrained affect scorer: sigma differs between agents by ~0.002 and changes every step.
    rng = np.random.default_rng(4)
    pos = np.tile(np.array([[0, 0], [0, 1], [1, 0], [5, 5]]), (3, 1, 1))  # [E=3, N=4, 2]
    pairs = neighbour_pairs(pos, 3.0)
    config = GroupingConfig(mode=mode, tau=0.0, order=DecisionOrder.INDEX)
    orders = []
    for _ in range(5):
        sigma = (0.5 + 0.002 * rng.standard_normal((3, 4))).astype(np.float32)
        groups = group_agents(config, pos, sigma, pairs, np.ones(len(pairs), np.float32))
        for e in range(3):  # inside every group the agents decide in ascending index
            for g in np.unique(groups.group_id[e]):
                members = np.flatnonzero(groups.group_id[e] == g)
                assert groups.order[e, members].tolist() == list(range(len(members)))
        orders.append(groups.order)
        assert np.array_equal(groups.sigma, sigma)  # the scores themselves are kept (the scorers' labels)
    assert all(np.array_equal(o, orders[0]) for o in orders)
    affect = group_agents(GroupingConfig(mode=mode, tau=0.0), pos, sigma, pairs, np.ones(len(pairs), np.float32))
    assert not np.array_equal(affect.order, orders[0])  # the affect order follows the noise


def test_random_mode_uses_uniform_scores_and_respects_cap() -> None:
    rng = np.random.default_rng(4)
    pos = rng.integers(0, 8, size=(3, 40, 2))
    pairs = neighbour_pairs(pos, 3.0)
    sigma, w = random_scores(np.random.default_rng(0), 3, 40, len(pairs))
    assert sigma.shape == (3, 40) and w.shape == (len(pairs),)
    assert 0.0 <= w.min() and w.max() <= 1.0
    config = GroupingConfig(mode=GroupingMode.RANDOM, tau=0.2, max_group_size=4)
    groups = group_agents(config, pos, sigma, pairs, w)
    again = group_agents(config, pos, *random_scores(np.random.default_rng(0), 3, 40, len(pairs))[:1], pairs, w)
    np.testing.assert_array_equal(groups.group_id, again.group_id)
    for e in range(3):
        assert np.bincount(groups.group_id[e]).max() <= 4
    assert build_group_index(groups).sizes.max() <= 4


def test_grouping_errors() -> None:
    pos = np.zeros((1, 3, 2), np.int64)
    with pytest.raises(ConfigError, match="needs candidate pairs"):
        group_agents(GroupingConfig(mode=GroupingMode.AUTO), pos, np.zeros((1, 3)))
    with pytest.raises(ConfigError, match="sigma must have shape"):
        group_agents(GroupingConfig(mode=GroupingMode.NONE), pos, np.zeros((3,)))
    with pytest.raises(ConfigError, match="2 scores for 1 pairs"):
        capped_components(3, np.array([[0, 1]]), np.array([0.9, 0.8]), 0.5, 4)
    with pytest.raises(ConfigError, match=r"pair ids must lie in \[0, 3\)"):
        capped_components(3, np.array([[0, 3]]), np.array([0.9]), 0.5, 4)
    two_envs = np.zeros((2, 3, 2), np.int64)
    with pytest.raises(ConfigError, match="two environment copies"):
        group_agents(GroupingConfig(), two_envs, np.zeros((2, 3)), np.array([[2, 3]]), np.array([0.9]))


def test_group_index_round_trip() -> None:
    rng = np.random.default_rng(5)
    n_envs, n = 4, 30
    pos = rng.integers(0, 10, size=(n_envs, n, 2))
    pairs = neighbour_pairs(pos, 2.0)
    sigma, w = random_scores(rng, n_envs, n, len(pairs))
    groups = group_agents(GroupingConfig(mode=GroupingMode.AUTO, tau=0.3), pos, sigma, pairs, w)
    gi = build_group_index(groups)
    g, k = gi.index.shape
    assert g == groups.n_groups.sum() and k == gi.sizes.max()
    # Every agent appears exactly once, at (its global group, its order).
    np.testing.assert_array_equal(gi.index[gi.agent_group, gi.agent_order], np.arange(n_envs * n))
    assert gi.mask.sum() == n_envs * n
    # Masks are left-aligned (positions 0..size-1) and groups stay inside their env copy.
    np.testing.assert_array_equal(gi.mask, np.arange(k)[None, :] < gi.sizes[:, None])
    assert np.all(gi.index[gi.mask] // n == np.repeat(gi.group_env, gi.sizes))
    # Inside each group, sigma is non-increasing along the decision order.
    flat_sigma = sigma.reshape(-1)
    for row, size in zip(gi.index, gi.sizes):
        s = flat_sigma[row[:size]]
        assert np.all(s[:-1] >= s[1:])


def test_group_index_rejects_inconsistent_assignment() -> None:
    bad = GroupAssignment(
        group_id=np.zeros((1, 2), np.int64), order=np.zeros((1, 2), np.int64), sigma=np.zeros((1, 2), np.float32)
    )
    with pytest.raises(ConfigError, match="inconsistent"):
        build_group_index(bad)
    gap = GroupAssignment(  # group 1 has orders {0, 2}: not left-aligned
        group_id=np.array([[0, 1, 1]]), order=np.array([[0, 0, 2]]), sigma=np.zeros((1, 3), np.float32)
    )
    with pytest.raises(ConfigError, match="inconsistent"):
        build_group_index(gap)
    missing = GroupAssignment(  # no group 1
        group_id=np.array([[0, 2]]), order=np.array([[0, 0]]), sigma=np.zeros((1, 2), np.float32)
    )
    with pytest.raises(ConfigError, match="inconsistent"):
        build_group_index(missing)


def test_the_random_copies_are_the_first_share_of_a_workers_copies() -> None:
    assert random_group_copies(16, 0.15).tolist() == [True, True] + [False] * 14  # round(2.4) = 2
    assert random_group_copies(4, 0.1) is None and random_group_copies(8, 0.0) is None


def test_randomised_scores_redraw_only_the_random_copies_scores() -> None:
    rng = np.random.default_rng(3)
    n_envs, n = 4, 6
    pos = rng.integers(0, 5, size=(n_envs, n, 2))
    pairs = neighbour_pairs(pos, 3.0)
    sigma = np.full((n_envs, n), 0.25, np.float32)
    w = np.full(pairs.shape[0], 0.125, np.float32)
    copies = np.array([True, False, True, False])
    new_sigma, new_w = randomised_scores(np.random.default_rng(7), sigma, pairs, w, copies)
    draws_sigma, draws_w = random_scores(np.random.default_rng(7), n_envs, n, pairs.shape[0])
    for e in range(n_envs):  # a loop over copies and pairs as the reference
        np.testing.assert_array_equal(new_sigma[e], draws_sigma[e] if copies[e] else sigma[e])
    for p, (i, _) in enumerate(pairs):
        assert new_w[p] == (draws_w[p] if copies[i // n] else w[p])
    assert new_sigma.dtype == np.float32 and new_w.dtype == np.float32
