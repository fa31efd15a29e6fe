"""actors/group_report.py: the grouping report's pure functions against loop references, and the report of
``evaluate_policy`` on policies whose grouping is known."""

from __future__ import annotations

import numpy as np
import pytest

from actors.evaluation import EVAL_SEED, evaluate_policy
from actors.group_report import GroupReport, any_within, group_rates, grouped_pairs, pair_index, pair_position
from env_server.scenarios import get_scenario
from tests.tiny import always_up_policy


def _any_within_loop(x: np.ndarray, live: np.ndarray, horizon: int, ahead: bool) -> np.ndarray:
    steps, envs, pairs = x.shape
    out = np.zeros_like(x)
    for t in range(steps):
        window = range(t, min(t + horizon, steps - 1) + 1) if ahead else range(max(t - horizon, 0), t + 1)
        for e in range(envs):
            for p in range(pairs):
                out[t, e, p] = any(x[s, e, p] and live[s, e] for s in window)
    return out


def _rates_loop(coupled: np.ndarray, grouped: np.ndarray, live: np.ndarray, h: int) -> tuple:
    steps, envs, pairs = coupled.shape
    truth = hit_r = chosen = hit_p = 0
    for t in range(steps):
        for e in range(envs):
            if not live[t, e]:
                continue
            for p in range(pairs):
                if coupled[t, e, p]:
                    truth += 1
                    hit_r += any(grouped[s, e, p] and live[s, e] for s in range(max(t - h, 0), t + 1))
                if grouped[t, e, p]:
                    chosen += 1
                    hit_p += any(coupled[s, e, p] and live[s, e] for s in range(t, min(t + h, steps - 1) + 1))
    return (hit_r / truth if truth else None, hit_p / chosen if chosen else None)


def _random_episodes(rng: np.random.Generator, steps: int = 12, envs: int = 5, pairs: int = 3):
    lengths = rng.integers(1, steps + 1, envs)
    live = np.arange(steps)[:, None] < lengths[None]  # [T, E]: one episode per copy, a prefix
    return rng.random((steps, envs, pairs)) < 0.2, rng.random((steps, envs, pairs)) < 0.4, live


def test_pairs_are_ordered_and_positions_invert_them() -> None:
    pairs = pair_index(4)
    assert pairs.tolist() == [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]
    assert pair_position(pairs, 4).tolist() == list(range(6))
    assert pair_position(np.array([[2, 3], [0, 2]]), 4).tolist() == [5, 1]
    assert pair_index(1).shape == (0, 2)


def test_grouped_pairs_match_a_loop() -> None:
    group_id = np.array([[0, 0, 1, 1], [0, 1, 2, 1], [0, 0, 0, 0]])
    expected = [[group_id[e, i] == group_id[e, j] for i, j in pair_index(4)] for e in range(3)]
    assert grouped_pairs(group_id).tolist() == expected


@pytest.mark.parametrize("horizon", [0, 1, 3, 20])
@pytest.mark.parametrize("ahead", [True, False])
def test_any_within_matches_a_loop(horizon: int, ahead: bool) -> None:
    rng = np.random.default_rng(horizon + 7 * ahead)
    x, _, live = _random_episodes(rng)
    assert np.array_equal(any_within(x, live, horizon, ahead=ahead), _any_within_loop(x, live, horizon, ahead))


@pytest.mark.parametrize("horizon", [0, 2, 5, 10])
def test_rates_match_a_loop(horizon: int) -> None:
    rng = np.random.default_rng(horizon)
    coupled, grouped, live = _random_episodes(rng)
    assert group_rates(coupled, grouped, live, horizon) == pytest.approx(_rates_loop(coupled, grouped, live, horizon))


def test_precision_looks_ahead_and_recall_behind() -> None:
    # One copy, one pair: grouped at steps 1-2, coupled at step 4 (the push after the grouping).
    live = np.ones((6, 1), bool)
    grouped = np.zeros((6, 1, 1), bool)
    grouped[1:3] = True
    coupled = np.zeros((6, 1, 1), bool)
    coupled[4] = True
    assert group_rates(coupled, grouped, live, 0) == (0.0, 0.0)
    assert group_rates(coupled, grouped, live, 1) == (0.0, 0.0)
    assert group_rates(coupled, grouped, live, 2) == (1.0, 0.5)  # step 2 sees step 4 ahead, step 1 does not
    assert group_rates(coupled, grouped, live, 3) == (1.0, 1.0)
    live[4:] = False  # the episode ended before the push: nothing to recall, nothing coupled ahead
    assert group_rates(coupled, grouped, live, 5) == (None, 0.0)


def test_the_report_counts_agent_steps_in_groups_of_two_or_more() -> None:
    report = GroupReport(mode="auto")
    coupled = np.zeros((2, 3), bool)
    coupled[0, 0] = True  # copy 0: pair (0, 1) coupled
    report.record(np.array([[0, 0, 1], [0, 1, 2]]), coupled, np.array([True, True]))
    report.record(np.array([[0, 1, 2], [0, 0, 0]]), np.zeros((2, 3), bool), np.array([True, False]))
    out = report.summary()
    assert out["grouping"] == "auto"
    assert out["grouped_fraction"] == pytest.approx(2 / 9)  # 2 grouped of 3 + 3 + 3 live agent-steps
    assert out["group_recall"] == 1.0 and out["coupled_pair_steps"] == 1 and out["grouped_pair_steps"] == 1
    assert out["group_precision"] == 1.0 and set(out["group_horizons"]) == {"0", "5", "20"}


def test_evaluation_reports_single_grouping_as_grouped_and_none_as_not() -> None:
    scenario = get_scenario("close-1b2a-10")
    single = evaluate_policy(always_up_policy("single"), 0, scenario, 0, 40, EVAL_SEED, group_report=True)
    none = evaluate_policy(always_up_policy("none"), 0, scenario, 0, 40, EVAL_SEED, group_report=True)
    s, n = single.summary(), none.summary()
    assert s["grouping"] == "single" and s["grouped_fraction"] == 1.0
    assert n["grouping"] == "none" and n["grouped_fraction"] == 0.0 and n["group_precision"] is None
    # The same greedy team in the same episodes: the same coupled pair-steps, all grouped or none.
    assert s["coupled_pair_steps"] == n["coupled_pair_steps"] > 0
    assert s["group_recall"] == 1.0 and n["group_recall"] == 0.0
    assert 0 < s["group_precision"] <= 1 and s["grouped_pair_steps"] == int(single.length.sum())
    assert "grouping" not in evaluate_policy(always_up_policy("single"), 0, scenario, 0, 4, EVAL_SEED).summary()
