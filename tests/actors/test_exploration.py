"""The training harness's exploration aids: push-cell shaping and the start curriculum, on hand-made maps."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from actors.curriculum import (ExplorationConfig, StartCurriculum, full_radius, place_boxes_near_goals, place_near_boxes,
                               push_zones)
from actors.rollout import RolloutSettings, RolloutWorker
from actors.shaping import PushCellShaping, push_cells
from env_server.core import BoxPushCore
from env_server.scenarios import build_layout, get_scenario, scenario_from_ascii
from env_server.state import EnvState
from learner.config import ConfigError, GroupingConfig, GroupingMode, ModelConfig
from learner.weights_io import policy_bytes

# The goal is above the box: its best push is up, so the push cells are the two cells below it.
ROOM = """
#########
#...G...#
#.......#
#...BB..#
#...BB..#
#.......#
#.A...A.#
#########
"""
MODEL = ModelConfig(embed_dim=16, num_heads=2, env_cnn_channels=(4, 8), box_cnn_channels=(4, 8), mixer_hidden=8,
                    state_dim=16, scoring_hidden=8)


def _shaping(text: str, coef: float = 1.0, cap: int = 10) -> tuple[PushCellShaping, BoxPushCore]:
    layout = build_layout(scenario_from_ascii(text, "close", 20))
    core = BoxPushCore(layout, n_envs=1, mode="close", max_steps=20)
    return PushCellShaping(layout.walls, core.best_push_dir, coef, cap), core


def _cost(shaping: PushCellShaping, agents: list[tuple[int, int]], boxes: list[tuple[int, int]]) -> float:
    agent_pos = np.array([agents], np.int16)
    box_pos = np.array([boxes], np.int16)
    return float(-shaping.potential(agent_pos, box_pos, np.zeros((1, len(boxes)), bool))[0] / shaping.coef)


def test_push_cells_lie_behind_the_box() -> None:
    assert push_cells(3, 4, 0) == (5, 4, 5, 5)  # up: below
    assert push_cells(3, 4, 1) == (2, 4, 2, 5)  # down: above
    assert push_cells(3, 4, 2) == (3, 6, 4, 6)  # left: to the right
    assert push_cells(3, 4, 3) == (3, 3, 4, 3)  # right: to the left


def test_cost_is_the_walking_distance_of_the_best_pair_to_the_push_cells() -> None:
    shaping, core = _shaping(ROOM)
    box = tuple(int(v) for v in core.state().box_pos[0, 0])
    assert box == (3, 4) and shaping.best_dir[box] == 0  # push up: cells (5, 4) and (5, 5)
    assert _cost(shaping, [(5, 4), (5, 5)], [box]) == 0
    assert _cost(shaping, [(5, 5), (5, 4)], [box]) == 0  # either agent may take either cell
    # (6, 2) -> (5, 4): 3 steps; (6, 6) -> (5, 5): 2 steps
    assert _cost(shaping, [(6, 2), (6, 6)], [box]) == 5
    # around the box: (2, 4) is above it, 3 + 1 ... the search walks around the footprint, not through it
    assert _cost(shaping, [(2, 3), (5, 5)], [box]) == 4  # (2,3) -> (3,3) -> (4,3) -> (5,3) -> (5,4)


def test_cost_is_capped_and_delivered_boxes_cost_nothing() -> None:
    shaping, _ = _shaping(ROOM, cap=2)
    assert _cost(shaping, [(1, 1), (1, 7)], [(3, 4)]) == 4  # both beyond the cap: 2 + 2
    delivered = shaping.potential(np.array([[[1, 1], [1, 7]]], np.int16), np.array([[[3, 4]]], np.int16),
                                  np.ones((1, 1), bool))
    assert delivered[0] == 0


def test_two_boxes_do_not_share_a_pusher() -> None:
    text = """
##########
#G.......#
#........#
#.BB..BB.#
#.BB..BB.#
#........#
#A.A.A.A.#
##########
"""
    shaping, core = _shaping(text)
    boxes = [tuple(int(v) for v in b) for b in core.state().box_pos[0]]
    cells = [push_cells(r, c, int(shaping.best_dir[r, c])) for r, c in boxes]
    agents = [cells[0][:2], cells[0][2:], cells[1][:2], cells[1][2:]]
    assert _cost(shaping, agents, boxes) == 0
    # with only two agents, the second box finds no free pair: it costs the cap twice
    assert _cost(shaping, agents[:2], boxes) == 2 * shaping.cap


def test_box_weight_pays_a_push_that_changes_direction() -> None:
    # The goal is up and to the right: from (2, 2) the box goes up, then right. The push up moves its
    # push cells from below it to its left, a walk of 6 for the pair.
    text = """
#########
#....G..#
#.......#
#.......#
#.BB....#
#.BB....#
#.AA....#
#########
"""
    layout = build_layout(scenario_from_ascii(text, "close", 20))
    core = BoxPushCore(layout, n_envs=1, mode="close", max_steps=20)
    agents = np.array([[[4, 2], [4, 3]], [[3, 2], [3, 3]]], np.int16)  # before and after the push up
    boxes = np.array([[[2, 2]], [[1, 2]]], np.int16)
    pushes = core.potential[boxes[:, 0, 0], boxes[:, 0, 1]][:, None]  # [2, 1]
    delivered = np.zeros((2, 1), bool)
    plain = PushCellShaping(layout.walls, core.best_push_dir, 0.1)
    weighted = PushCellShaping(layout.walls, core.best_push_dir, 0.1, box_weight=10, box_potential=core.potential)
    assert pushes[0, 0] == pushes[1, 0] + 1 and core.best_push_dir[1, 2] != core.best_push_dir[2, 2]
    before, after = plain.potential(agents, boxes, delivered)
    walk = round(float(before - after) / 0.1)
    assert walk > 0  # without the box term the push lowers Phi by the walk to the new push cells
    w_before, w_after = weighted.potential(agents, boxes, delivered, pushes)
    assert np.isclose(w_before, before - 0.1 * 10 * pushes[0, 0]) and np.isclose(w_after, after - 0.1 * 10 * pushes[1, 0])
    assert w_after - w_before == pytest.approx(0.1 * (10 - walk), abs=1e-5) and w_after > w_before
    # A box that can no longer reach a goal counts one push more than the farthest live anchor.
    dead = weighted.potential(agents[:1], boxes[:1], delivered[:1], np.array([[2**30]]))
    finite = core.potential[core.potential < 2**30].max()
    assert np.isclose(dead[0], before - 0.1 * 10 * (finite + 1))
    with pytest.raises(ValueError, match="pushes left"):
        weighted.potential(agents, boxes, delivered)
    with pytest.raises(ValueError, match="box potential"):
        PushCellShaping(layout.walls, core.best_push_dir, 0.1, box_weight=1.0)
    with pytest.raises(ConfigError, match="shaping_box_weight"):
        ExplorationConfig(shaping_box_weight=-1.0)


@pytest.mark.parametrize("box_weight", [0.0, 2.0])
def test_shaped_rewards_are_the_potential_difference_of_each_step(box_weight: float) -> None:
    # One push from the goal: random play terminates some episodes, truncation ends the others.
    text = """
########
#..G...#
#..BB..#
#..BB..#
#..AA..#
#......#
########
"""
    scenario = scenario_from_ascii(text, "close", 6)
    gamma = 0.9
    torch.manual_seed(0)  # the policy's initial weights: near-uniform play, whatever tests ran before
    settings = RolloutSettings(n_envs=64, rollout_length=24, seed=3, map_seed=0, gamma=gamma,
                               exploration=ExplorationConfig(shaping_coef=0.5, curriculum=False,
                                                             shaping_box_weight=box_weight))
    worker = RolloutWorker(0, scenario, settings, MODEL, GroupingConfig(mode=GroupingMode.SINGLE))
    plain_worker = RolloutWorker(0, scenario, RolloutSettings(n_envs=64, rollout_length=24, seed=3, map_seed=0),
                                 MODEL, GroupingConfig(mode=GroupingMode.SINGLE))
    plain_worker.set_weights(policy_bytes(worker.policy, 0))
    worker.set_weights(policy_bytes(worker.policy, 0))
    batch, plain = worker.rollout(), plain_worker.rollout()
    assert np.array_equal(plain.actions, batch.actions)  # shaping changes rewards, never the play
    phi = np.stack([worker.shaping.potential(batch.agent_pos[t], batch.box_pos[t], batch.delivered[t],
                                             batch.potential[t]) for t in range(batch.steps + 1)])  # [T + 1, E]
    shaping = batch.reward - plain.reward
    inside = ~(batch.terminated | batch.truncated)
    expected = gamma * phi[1:] - phi[:-1]
    assert np.allclose(shaping[inside], expected[inside], atol=1e-5)
    assert batch.terminated.any()
    assert np.allclose(shaping[batch.terminated], -phi[:-1][batch.terminated], atol=1e-5)  # Phi(terminal) = 0
    assert np.allclose(batch.episodes.returns.sum(), plain.episodes.returns.sum())  # reported returns: the env's


def test_placement_near_boxes_respects_the_radius_and_the_rules() -> None:
    layout = build_layout(scenario_from_ascii(ROOM, "close", 20))
    core = BoxPushCore(layout, n_envs=1, mode="close", max_steps=20)
    best_dir = core.best_push_dir
    rng = np.random.default_rng(0)
    state = core.snapshot(0)
    for radius in (0, 1, 3):
        for _ in range(20):
            agents = place_near_boxes(state, layout.walls, best_dir, radius, rng)
            assert len({tuple(a) for a in agents}) == 2 and not layout.walls[agents[:, 0], agents[:, 1]].any()
            cells = np.array([[5, 4], [5, 5]])
            dist = np.abs(agents[:, None, :] - cells[None]).sum(-1)  # [agent, cell]
            assert min(dist[0, 0] + dist[1, 1], dist[0, 1] + dist[1, 0]) <= 2 * radius
            assert not ((agents[:, 0] >= 3) & (agents[:, 0] <= 4) & (agents[:, 1] >= 4) & (agents[:, 1] <= 5)).any()
    assert {tuple(a) for a in place_near_boxes(state, layout.walls, best_dir, 0, rng)} == {(5, 4), (5, 5)}


# Two boxes, one goal: the reverse curriculum must move both to anchors close to it without overlaps.
TWO_BOX_ROOM = """
##########
#........#
#.BB..G..#
#.BB.....#
#........#
#.....BB.#
#.A...BB.#
#.A......#
##########
"""


def test_box_placement_draws_free_anchors_within_the_push_budget() -> None:
    layout = build_layout(scenario_from_ascii(TWO_BOX_ROOM, "close", 20))
    core = BoxPushCore(layout, n_envs=1, mode="close", max_steps=20)
    potential, best_dir = core.potential, core.best_push_dir
    rng = np.random.default_rng(0)
    state = core.snapshot(0)
    seen: set[tuple[int, int]] = set()
    for budget in (1, 2, 4):
        for _ in range(30):
            boxes = place_boxes_near_goals(state, layout.walls, potential, best_dir, budget, rng)
            pots = potential[boxes[:, 0], boxes[:, 1]]
            assert ((pots >= 1) & (pots <= budget)).all() and (best_dir[boxes[:, 0], boxes[:, 1]] >= 0).all()
            cells = {(int(r) + dr, int(c) + dc) for r, c in boxes for dr in (0, 1) for dc in (0, 1)}
            assert len(cells) == 8 and not any(layout.walls[cell] for cell in cells)  # no overlap, no wall
            seen.update(tuple(b) for b in boxes.tolist())
    assert len(seen) > 4  # drawn, not fixed
    gone = EnvState(state.agent_pos, state.box_pos, np.array([True, False]), state.last_action, 0)
    moved = place_boxes_near_goals(gone, layout.walls, potential, best_dir, 1, rng)
    assert tuple(moved[0]) == tuple(state.box_pos[0])  # a delivered box is left alone


def test_reverse_curriculum_level_zero_is_one_push_with_the_pushers_in_place() -> None:
    scenario = get_scenario("close-1b2a-10")
    core = BoxPushCore(build_layout(scenario, 0), n_envs=16, mode="close", max_steps=scenario.max_steps)
    curriculum = StartCurriculum(ExplorationConfig(scenario_fraction=0.0), core, seed=3)
    curriculum.restart(np.arange(16))
    state = core.state()
    boxes = state.box_pos[:, 0]
    assert (core.potential[boxes[:, 0], boxes[:, 1]] == 1).all()
    for e in range(16):
        r, c = boxes[e]
        r1, c1, r2, c2 = push_cells(int(r), int(c), int(core.best_push_dir[r, c]))
        assert {tuple(a) for a in state.agent_pos[e].tolist()} == {(r1, c1), (r2, c2)}
    # One joint push in the best direction delivers every box.
    actions = np.array([[core.best_push_dir[r, c] + 1] * 2 for r, c in boxes])
    assert core.step(actions).success.all()


def test_curriculum_radius_grows_with_success_until_the_scenario_distribution() -> None:
    scenario = get_scenario("close-1b2a-10")
    core = BoxPushCore(build_layout(scenario, 0), n_envs=4, mode="close", max_steps=scenario.max_steps)
    config = ExplorationConfig(curriculum=True, start_radius=0, radius_growth=4, promote_success=0.5,
                               promote_window=8, scenario_fraction=0.0)
    curriculum = StartCurriculum(config, core, seed=0)
    ids = np.arange(4)
    curriculum.restart(ids)
    assert curriculum.from_curriculum.all() and curriculum.radius == 0
    curriculum.record(ids, np.zeros(4, bool))
    curriculum.record(ids, np.zeros(4, bool))
    assert curriculum.radius == 0  # failures do not promote
    radii = []
    while curriculum.active:
        curriculum.restart(ids)
        curriculum.record(ids, np.ones(4, bool))
        radii.append(curriculum.radius)
        assert len(radii) < 100
    assert radii == sorted(radii) and radii[-1] >= curriculum.max_radius
    curriculum.restart(ids)
    assert not curriculum.from_curriculum.any()  # from now on every start is the scenario's own


def _full_radius_by_loops(walls: np.ndarray, potential: np.ndarray, best_dir: np.ndarray) -> int:
    """The reference: the smallest R with every pushable anchor within R + 1 pushes and every free cell
    within Manhattan R of every push cell, by trying each R."""
    h, w = walls.shape
    anchors = [(r, c) for r in range(h) for c in range(w) if potential[r, c] >= 1 and best_dir[r, c] >= 0]
    cells = [cell for r, c in anchors for cell in np.array(push_cells(r, c, int(best_dir[r, c]))).reshape(2, 2)]
    free = [(r, c) for r in range(h) for c in range(w) if not walls[r, c]]
    for radius in range(h + w + 1):
        if all(potential[a] <= radius + 1 for a in anchors) and all(
                abs(pr - fr) + abs(pc - fc) <= radius for pr, pc in cells for fr, fc in free):
            return radius
    raise AssertionError("no radius covers the map")


@pytest.mark.parametrize("name", ["room", "two-box-room", "close-1b2a-10", "close-2b4a-14"])
def test_the_curriculum_ends_at_the_first_level_that_covers_every_start(name: str) -> None:
    if name == "room":
        scenario = scenario_from_ascii(ROOM, "close", 20)
    elif name == "two-box-room":
        scenario = scenario_from_ascii(TWO_BOX_ROOM, "close", 20)
    else:
        scenario = get_scenario(name)
    core = BoxPushCore(build_layout(scenario, 0), n_envs=1, mode="close", max_steps=20)
    walls, potential, best_dir = core.layout.walls, core.potential, core.best_push_dir
    expected = _full_radius_by_loops(walls, potential, best_dir)
    assert full_radius(walls, potential, best_dir) == expected
    assert StartCurriculum(ExplorationConfig(), core, seed=0).max_radius == expected
    if name == "close-1b2a-10":
        assert expected == 14  # a corner-to-corner walk of the 8x8 floor; the boxes need at most 6 pushes
    # every push cell lies on the floor inside the border wall: the walk never exceeds the floor's diameter.
    assert expected <= (walls.shape[0] - 3) + (walls.shape[1] - 3)


def test_exploration_config_is_validated() -> None:
    with pytest.raises(ConfigError, match="shaping_coef"):
        ExplorationConfig(shaping_coef=-1.0)
    with pytest.raises(ConfigError, match="promote_success"):
        ExplorationConfig(promote_success=0.0)


def test_a_promotion_grows_the_radius_by_the_step_or_the_factor_whichever_is_more() -> None:
    from actors.curriculum import next_radius

    assert [next_radius(r, 1, 1.0, 14) for r in (0, 5, 13, 14)] == [1, 6, 14, 14]  # additive, capped at the full radius
    levels = [4]
    while levels[-1] < 46:  # the full radius of the 30x30 scenarios
        levels.append(next_radius(levels[-1], 1, 1.25, 46))
    # 4 + 1 = 5, then ceil(5 x 1.25) = 7, 9, 12, 15, 19, 24, 30, 38 and 48 capped at 46: 10 promotions, not 42.
    assert levels == [4, 5, 7, 9, 12, 15, 19, 24, 30, 38, 46]
    assert next_radius(0, 1, 1.25, 46) == 1 and next_radius(2, 1, 1.25, 46) == 3  # short levels grow one cell
    with pytest.raises(ConfigError, match="radius_growth_factor"):
        ExplorationConfig(radius_growth_factor=0.9)
    # Through the curriculum: one promotion from radius 8 with factor 1.5 on close-1b2a-10 (full radius 14).
    scenario = get_scenario("close-1b2a-10")
    core = BoxPushCore(build_layout(scenario, 0), n_envs=4, mode="close", max_steps=scenario.max_steps)
    config = ExplorationConfig(start_radius=8, radius_growth_factor=1.5, promote_success=0.5, promote_window=4,
                               scenario_fraction=0.0)
    curriculum = StartCurriculum(config, core, seed=0)
    ids = np.arange(4)
    curriculum.restart(ids)
    curriculum.record(ids, np.ones(4, bool))
    assert curriculum.radius == 12
    curriculum.restart(ids)
    curriculum.record(ids, np.ones(4, bool))
    assert curriculum.radius == 14 and not curriculum.active


def test_a_curriculum_start_is_truncated_at_its_level_horizon_and_counts_its_own_steps() -> None:
    scenario = get_scenario("close-1b2a-10")  # T = 50
    config = ExplorationConfig(scenario_fraction=0.0, curriculum_horizon=4, curriculum_horizon_growth=3)
    core = BoxPushCore(build_layout(scenario, 0), n_envs=8, mode="close", max_steps=scenario.max_steps)
    curriculum = StartCurriculum(config, core, seed=0)
    assert [curriculum.horizon(level) for level in (0, 2, 20)] == [4, 10, 50]  # capped at T
    assert StartCurriculum(ExplorationConfig(), core, seed=0).horizon(0) == 50  # off: every episode gets T
    curriculum.restart(np.arange(8))
    assert (core.steps == 46).all() and (curriculum.start_step == 46).all()
    stay = np.zeros((8, 2), np.int64)
    for _ in range(3):
        assert not core.step(stay).truncated.any()
    assert core.step(stay).truncated.all()  # the fourth step ends the level-0 start
    # Through a rollout worker: every episode of a standing team lasts the horizon, and is reported so.
    settings = RolloutSettings(n_envs=8, rollout_length=12, seed=3, map_seed=0, exploration=config)
    worker = RolloutWorker(0, scenario, settings, MODEL, GroupingConfig(mode=GroupingMode.SINGLE))
    worker.policy.requires_grad_(False)
    for module in worker.policy.modules():  # a policy that always stays: its logits favour action 0 hugely
        if isinstance(module, torch.nn.Linear) and module.out_features == 5:
            module.weight.zero_()
            module.bias.copy_(torch.tensor([50.0, 0, 0, 0, 0]))
    batch = worker.rollout()
    assert (batch.actions == 0).all()
    assert batch.truncated[3::4].all() and not np.delete(batch.truncated, [3, 7, 11], axis=0).any()
    assert (batch.episodes.length == 4).all() and len(batch.episodes.length) == 24  # 12 steps, 3 per copy
    with pytest.raises(ConfigError, match="curriculum_horizon"):
        ExplorationConfig(curriculum_horizon=-1)


def test_push_zones_hold_the_footprint_the_cells_moved_into_and_the_push_cells() -> None:
    core = BoxPushCore(build_layout(get_scenario("close-2b4a-14"), 0), n_envs=1, mode="close", max_steps=10)
    best_dir = core.best_push_dir
    anchors = np.argwhere(best_dir >= 0)
    zones = push_zones(anchors, best_dir)
    for (r, c), zone in zip(anchors, zones, strict=True):
        k = int(best_dir[r, c])
        dr, dc = ((-1, 0), (1, 0), (0, -1), (0, 1))[k]
        r1, c1, r2, c2 = push_cells(int(r), int(c), k)
        footprint = {(r + i, c + j) for i in (0, 1) for j in (0, 1)}
        expected = footprint | {(y + dr, x + dc) for y, x in footprint} | {(r1, c1), (r2, c2)}
        assert {tuple(cell) for cell in zone.tolist()} == expected


def test_two_box_level_zero_starts_are_won_by_every_pair_pushing_at_once() -> None:
    # Two boxes and two goals: boxes one push from one goal may face each other, or a pair stand in the
    # other box's way; the placement keeps every box's next push clear of the others'.
    scenario = get_scenario("close-2b4a-14")
    n = 300
    core = BoxPushCore(build_layout(scenario, 0), n_envs=n, mode="close", max_steps=scenario.max_steps)
    curriculum = StartCurriculum(ExplorationConfig(scenario_fraction=0.0), core, seed=4)
    curriculum.restart(np.arange(n))
    state = core.state()
    best_dir = core.best_push_dir
    actions = np.zeros((n, 4), np.int64)
    for e in range(n):
        zones = push_zones(state.box_pos[e].astype(np.int64), best_dir)
        assert not {tuple(z) for z in zones[0].tolist()} & {tuple(z) for z in zones[1].tolist()}
        for (r, c) in state.box_pos[e]:
            r1, c1, r2, c2 = push_cells(int(r), int(c), int(best_dir[r, c]))
            for i, cell in enumerate(state.agent_pos[e].tolist()):
                if tuple(cell) in ((r1, c1), (r2, c2)):
                    actions[e, i] = best_dir[r, c] + 1
    assert (actions > 0).all()  # every agent stands on a push cell
    assert core.step(actions).success.all()


@pytest.mark.parametrize("per_box", [True, False])
def test_a_promotion_measures_the_boxes_delivered_or_the_episodes_won(per_box: bool) -> None:
    scenario = get_scenario("close-2b4a-14")
    core = BoxPushCore(build_layout(scenario, 0), n_envs=4, mode="close", max_steps=scenario.max_steps)
    config = ExplorationConfig(scenario_fraction=0.0, promote_success=0.5, promote_window=8, promote_per_box=per_box)
    curriculum = StartCurriculum(config, core, seed=0)
    ids = np.arange(4)
    for _ in range(2):  # 8 episodes, each with one of its two boxes delivered: no episode won
        curriculum.restart(ids)
        curriculum.record(ids, np.zeros(4, bool), reach=np.full(4, 0.5))
    assert curriculum.radius == (1 if per_box else 0)
    curriculum.restart(ids)
    curriculum.record(ids, np.ones(4, bool))  # without a reach, the episodes' success counts
    curriculum.restart(ids)
    curriculum.record(ids, np.ones(4, bool))
    assert curriculum.radius == (2 if per_box else 1)  # eight won episodes fill the window either way
