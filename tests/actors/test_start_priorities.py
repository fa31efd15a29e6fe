"""Prioritised start anchors (actors.start_priorities) and the curriculum's weighted box placement."""

from __future__ import annotations

import numpy as np
import pytest

from actors.curriculum import ExplorationConfig, StartCurriculum, place_boxes_near_goals
from actors.start_priorities import PRIOR_SUCCESS, StartPriorities
from env_server.core import BoxPushCore
from env_server.scenarios import build_layout, get_scenario
from learner.config import ConfigError


def reference_success(outcomes: list[tuple[tuple[int, int], bool]], shape: tuple[int, int], rate: float) -> np.ndarray:
    """The moving average, one outcome at a time, written out."""
    s = np.full(shape, PRIOR_SUCCESS)
    for (r, c), ok in outcomes:
        s[r, c] = (1 - rate) * s[r, c] + rate * float(ok)
    return s


def test_moving_average_matches_the_reference_and_weights_favour_failures() -> None:
    rng = np.random.default_rng(0)
    outcomes = [((int(rng.integers(3)), int(rng.integers(4))), bool(rng.random() < 0.5)) for _ in range(200)]
    priorities = StartPriorities(3, 4, rate=0.2, floor=0.1)
    for start in range(0, 200, 7):  # batches of outcomes, an anchor repeated within one
        chunk = outcomes[start : start + 7]
        priorities.record(np.array([a for a, _ in chunk]), np.array([ok for _, ok in chunk]))
    np.testing.assert_allclose(priorities.success, reference_success(outcomes, (3, 4), 0.2))
    np.testing.assert_allclose(priorities.weights(), 0.1 + 1 - priorities.success)
    fresh = StartPriorities(2, 2, rate=0.5, floor=0.1)
    fresh.record(np.array([[0, 0], [0, 0], [1, 1]]), np.array([True, True, False]))
    w = fresh.weights()
    assert w[1, 1] > w[0, 1] > w[0, 0] > 0.1  # failed > untried > solved > floor
    with pytest.raises(ValueError, match="outcomes"):
        fresh.record(np.array([[0, 0]]), np.array([True, False]))


def test_weighted_box_placement_follows_the_weights() -> None:
    scenario = get_scenario("close-1b2a-10")
    core = BoxPushCore(build_layout(scenario, 0), n_envs=1, mode="close", max_steps=scenario.max_steps)
    state = core.snapshot(0)
    weights = np.full(core.potential.shape, 1e-9)
    weights[1, 2] = 1.0  # the one anchor one push right of the goal
    rng = np.random.default_rng(1)
    picks = [tuple(place_boxes_near_goals(state, core.layout.walls, core.potential, core.best_push_dir, 1, rng,
                                          weights)[0]) for _ in range(50)]
    assert set(picks) == {(1, 2)}
    weights[2, 5] = 1.0
    picks = [tuple(place_boxes_near_goals(state, core.layout.walls, core.potential, core.best_push_dir, 1, rng,
                                          weights)[0]) for _ in range(400)]
    assert set(picks) == {(1, 2), (2, 5)} and 150 < picks.count((1, 2)) < 250


def test_curriculum_moves_its_starts_to_the_anchors_that_fail() -> None:
    scenario = get_scenario("close-1b2a-10")
    n = 64
    core = BoxPushCore(build_layout(scenario, 0), n_envs=n, mode="close", max_steps=scenario.max_steps)
    config = ExplorationConfig(scenario_fraction=0.0, prioritise_starts=True, priority_rate=0.5, priority_floor=0.05,
                               priority_fraction=0.5, promote_success=1.0)
    curriculum = StartCurriculum(config, core, seed=0)
    ids = np.arange(n)
    for _ in range(20):  # every box delivered but those that start in column 2 (a push to the right)
        curriculum.restart(ids)
        anchors = core.state().box_pos[:, 0]
        np.testing.assert_array_equal(curriculum.start_anchors[:, 0], anchors)
        delivered = anchors[:, 1:2] != 2  # [E, M]
        curriculum.record(ids, delivered[:, 0], delivered)
    shares = []
    for _ in range(10):
        curriculum.restart(ids)
        column_2 = core.state().box_pos[:, 0, 1] == 2
        shares.append((column_2[curriculum.prioritised].mean(), column_2[~curriculum.prioritised].mean()))
    prioritised, uniform = np.mean(shares, axis=0)
    assert 0.3 < curriculum.prioritised.mean() < 0.7  # priority_fraction of the starts
    assert prioritised > 0.8 and uniform < 0.5  # uniform: 2 of the 6 level-0 anchors
    with pytest.raises(ValueError, match="delivered"):
        curriculum.record(ids, np.ones(n, bool))


def test_only_the_uniform_starts_decide_a_promotion() -> None:
    scenario = get_scenario("close-1b2a-10")
    n = 64
    core = BoxPushCore(build_layout(scenario, 0), n_envs=n, mode="close", max_steps=scenario.max_steps)
    config = ExplorationConfig(scenario_fraction=0.0, prioritise_starts=True, priority_fraction=0.5,
                               promote_success=0.5, promote_window=8)
    curriculum = StartCurriculum(config, core, seed=1)
    ids = np.arange(n)
    for _ in range(5):  # the prioritised starts succeed, the uniform ones fail: no promotion
        curriculum.restart(ids)
        ok = curriculum.prioritised.copy()
        curriculum.record(ids, ok, ok[:, None])
    assert curriculum.radius == 0
    curriculum.restart(ids)
    ok = ~curriculum.prioritised
    curriculum.record(ids, ok, ok[:, None])
    assert curriculum.radius == 1


def test_after_the_curriculum_a_share_of_starts_goes_where_the_team_fails() -> None:
    scenario = get_scenario("close-1b2a-10")
    n = 200
    core = BoxPushCore(build_layout(scenario, 0), n_envs=n, mode="close", max_steps=scenario.max_steps)
    config = ExplorationConfig(hard_start_fraction=0.4, priority_rate=0.5, priority_floor=0.05)
    curriculum = StartCurriculum(config, core, seed=3)
    ids = np.arange(n)
    assert curriculum.active and not curriculum.replaying and curriculum.needs_delivered
    curriculum.radius = curriculum.max_radius  # the curriculum has ended
    assert not curriculum.active and curriculum.replaying and curriculum.needs_delivered
    for _ in range(10):  # every box delivered but those that start in column 2 (a push to the right)
        core.reset(env_ids=ids)
        curriculum.restart(ids)
        anchors = core.state().box_pos[:, 0]
        np.testing.assert_array_equal(curriculum.start_anchors[:, 0], anchors)
        delivered = anchors[:, 1:2] != 2
        curriculum.record(ids, delivered[:, 0], delivered)
    assert curriculum.radius == curriculum.max_radius  # nothing to promote once replaying
    core.reset(env_ids=ids)
    curriculum.restart(ids)
    hard = curriculum.from_curriculum
    assert 0.3 < hard.mean() < 0.5 and (curriculum.prioritised == hard).all()
    column_2 = core.state().box_pos[:, 0, 1] == 2
    assert column_2[hard].mean() > 0.6 > column_2[~hard].mean()  # the scenario's own starts: about a quarter
    plain = StartCurriculum(ExplorationConfig(), core, seed=3)
    plain.radius = plain.max_radius
    assert not plain.replaying and not plain.needs_delivered
    plain.restart(ids)
    assert not plain.from_curriculum.any()


def test_priority_settings_are_validated() -> None:
    with pytest.raises(ConfigError, match="priority_rate"):
        ExplorationConfig(priority_rate=0.0)
    with pytest.raises(ConfigError, match="priority_floor"):
        ExplorationConfig(priority_floor=0.0)
    with pytest.raises(ConfigError, match="priority_fraction"):
        ExplorationConfig(priority_fraction=1.0)
