"""BoxPushCore: the fast kernels against the pure-Python reference, invariants, determinism,
snapshots, branches, the local counterfactual against the naive one, observations, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from env_server.ascii_map import parse_ascii
from env_server.constants import NUM_ACTIONS, UNREACHABLE, Mode
from env_server.core import BoxPushCore, EnvState, occupancy_consistent
from env_server.errors import BoxPushError
from env_server.layout import Layout
from env_server.placement import sample_placement
from env_server.potential import box_potential
from tests.env_server.random_worlds import neighbour_pairs, push_biased_actions, random_walls, random_world
from tests.env_server.reference_step import RefWorld, reference_counterfactual, reference_observe, reference_step


# ---------------------------------------------------------------------- the reference world (tests/env_server/random_worlds.py makes the states)


def ref_world(layout: Layout, core: BoxPushCore) -> RefWorld:
    return RefWorld(walls=layout.walls, goal_mask=layout.goal_mask, potential=core.potential,
                    close=core.mode is Mode.CLOSE)


SCALES = [  # (h, w, agents, boxes, wall density)
    (6, 6, 6, 1, 0.0),
    (8, 9, 14, 3, 0.05),
    (10, 10, 30, 6, 0.1),
    (12, 14, 40, 10, 0.15),
    (16, 16, 20, 12, 0.2),
    (14, 14, 24, 14, 0.0),
]


# ---------------------------------------------------------------------- kernel vs reference


@pytest.mark.parametrize("mode", [Mode.CLOSE, Mode.NORMAL])
def test_step_matches_the_reference_on_random_crowded_states(mode: Mode) -> None:
    rng = np.random.default_rng(11 if mode is Mode.CLOSE else 12)
    n_moves = n_deliveries = n_penalised = 0
    for trial in range(60):
        h, w, n, m, density = SCALES[trial % len(SCALES)]
        layout, state = random_world(rng, h, w, n, m, density)
        core = BoxPushCore(layout, n_envs=3, mode=mode, max_steps=10_000, seed=trial)
        world = ref_world(layout, core)
        for e in range(3):
            core.restore(e, state)
        refs = [(state.agent_pos.tolist(), state.box_pos.tolist(), state.delivered.tolist()) for _ in range(3)]
        for _ in range(8):
            s = core.state()
            acts = push_biased_actions(rng, layout.walls, s.agent_pos, s.box_pos, s.delivered)
            res = core.step(acts)
            s = core.state()
            for e in range(3):
                agents, boxes, delivered = refs[e]
                ref = reference_step(world, agents, boxes, delivered, acts[e].tolist())
                assert s.agent_pos[e].tolist() == [list(p) for p in ref.agents]
                assert s.box_pos[e].tolist() == [list(b) for b in ref.boxes]
                assert s.delivered[e].tolist() == ref.delivered
                assert res.reward[e] == pytest.approx(ref.reward, abs=1e-5)
                n_moves += sum(a != b for a, b in zip(boxes, [list(b) for b in ref.boxes]))
                n_deliveries += sum(ref.delivered) - sum(delivered)
                n_penalised += ref.reward < 0
                refs[e] = ([list(p) for p in ref.agents], [list(b) for b in ref.boxes], ref.delivered)
            assert s.last_action.tolist() == acts.tolist()
            assert occupancy_consistent(core)
    # the random states must exercise the interesting rules, not only free walking
    assert n_moves > (100 if mode is Mode.CLOSE else 300) and n_deliveries > 5
    if mode is Mode.CLOSE:
        assert n_penalised > 500


def test_observations_match_the_reference_on_random_states() -> None:
    rng = np.random.default_rng(5)
    for trial in range(40):
        h, w, n, m, density = SCALES[trial % len(SCALES)]
        layout, state = random_world(rng, h + trial % 7, w, min(n, 15), m, density)
        x, far = trial % 4, trial % 8 >= 4
        core = BoxPushCore(layout, n_envs=2, obs_boxes=x, seed=trial, far_boxes=far)
        core.restore(1, state)
        world = ref_world(layout, core)
        obs = core.observe()
        for e, st in ((0, core.snapshot(0)), (1, state)):
            grid, mask = reference_observe(world, st.agent_pos.tolist(), st.box_pos.tolist(), st.delivered.tolist(), x,
                                           far)
            np.testing.assert_array_equal(obs.grid[e], grid)
            np.testing.assert_array_equal(obs.box_mask[e], mask)


# ---------------------------------------------------------------------- invariants, determinism


def check_invariants(core: BoxPushCore) -> None:
    """No overlaps, nothing on walls, and the grids agree with the positions."""
    s = core.state()
    walls = core.layout.walls
    for e in range(core.n_envs):
        cells = np.zeros(walls.shape, dtype=np.int32)
        np.add.at(cells, (s.agent_pos[e, :, 0], s.agent_pos[e, :, 1]), 1)
        live = s.box_pos[e][~s.delivered[e]]
        for dr in (0, 1):
            for dc in (0, 1):
                np.add.at(cells, (live[:, 0] + dr, live[:, 1] + dc), 1)
        assert cells.max() <= 1, "two entities overlap"
        assert not (cells.astype(bool) & walls).any(), "an entity is on a wall"
    assert occupancy_consistent(core)


@pytest.mark.parametrize(
    ("h", "w", "n", "m", "n_envs", "steps"),
    [(10, 10, 20, 4, 16, 300), (30, 30, 12, 6, 8, 400), (100, 100, 100, 50, 2, 150)],
)
def test_invariants_over_long_random_rollouts(h: int, w: int, n: int, m: int, n_envs: int, steps: int) -> None:
    rng = np.random.default_rng(h)
    walls = random_walls(rng, h, w, 0.05)
    walls[1:-1, 1:-1] &= rng.random((h - 2, w - 2)) < 0.5  # thin the obstacles so boxes can reach the goals
    floor = np.argwhere(~walls)
    goals = floor[rng.choice(len(floor), size=max(1, m // 4), replace=False)]
    layout = Layout(walls=walls, goals=goals, n_agents=n, n_boxes=m)
    core = BoxPushCore(layout, n_envs=n_envs, max_steps=60, seed=1, auto_reset=True)
    left = (~core.state().delivered).sum(1)
    pushes = 0
    for _ in range(steps):
        s = core.state()
        before = s.box_pos.copy()
        res = core.step(push_biased_actions(rng, walls, s.agent_pos, s.box_pos, s.delivered, p_push=0.8))
        check_invariants(core)
        now = (~core.state().delivered).sum(1)
        done = res.terminated | res.truncated
        assert np.all(now[~done] <= left[~done]), "the box count grew"
        assert np.all(now[done] == m) and np.all(core.steps[done] == 0)
        pushes += int((core.state().box_pos != before).any(-1)[~done].sum())
        left = now
    assert pushes > 0


def test_same_seed_same_episodes_and_other_seed_other_placements() -> None:
    rng = np.random.default_rng(0)
    walls = random_walls(rng, 20, 20, 0.03)
    layout = Layout(walls=walls, goals=np.argwhere(~walls)[-1:], n_agents=10, n_boxes=4)
    a = BoxPushCore(layout, n_envs=4, seed=7, max_steps=25, auto_reset=True)
    b = BoxPushCore(layout, n_envs=4, seed=7, max_steps=25, auto_reset=True)
    c = BoxPushCore(layout, n_envs=4, seed=8, max_steps=25, auto_reset=True)
    assert not np.array_equal(a.state().agent_pos, c.state().agent_pos)
    assert not np.array_equal(a.state().agent_pos[0], a.state().agent_pos[1]), "copies must differ"
    for _ in range(60):
        acts = rng.integers(0, 5, size=(4, 10))
        ra, rb = a.step(acts), b.step(acts)
        np.testing.assert_array_equal(ra.reward, rb.reward)
        np.testing.assert_array_equal(a.state().agent_pos, b.state().agent_pos)
        np.testing.assert_array_equal(a.state().box_pos, b.state().box_pos)
        np.testing.assert_array_equal(a.observe().grid, b.observe().grid)
    c.reset(seed=7)
    fresh = BoxPushCore(layout, n_envs=4, seed=7)
    np.testing.assert_array_equal(c.state().agent_pos, fresh.state().agent_pos)
    np.testing.assert_array_equal(c.state().box_pos, fresh.state().box_pos)


def test_auto_reset_reports_the_finished_episode_then_starts_a_new_one() -> None:
    layout = parse_ascii(PADDED_MAP)
    core = BoxPushCore(layout, n_envs=2, max_steps=3, auto_reset=True)
    core.step(np.array([[0, 0, 0], [4, 0, 0]]))
    core.step(np.zeros((2, 3), dtype=np.int8))
    res = core.step(np.zeros((2, 3), dtype=np.int8))
    assert res.truncated.tolist() == [True, True] and res.steps.tolist() == [3, 3]
    assert core.steps.tolist() == [0, 0]
    np.testing.assert_array_equal(core.state().agent_pos[1], layout.agents)
    assert core.state().last_action[1].tolist() == [0, 0, 0]


# ---------------------------------------------------------------------- snapshots and branches


def test_snapshot_restore_replays_the_same_future() -> None:
    rng = np.random.default_rng(3)
    layout, state = random_world(rng, 12, 12, 20, 5)
    core = BoxPushCore(layout, n_envs=2, seed=0, max_steps=1000)
    core.restore(0, state)
    snap = core.snapshot(0)
    actions = [push_biased_actions(rng, layout.walls, *_apd(core)) for _ in range(10)]
    first = [core.step(a).reward.copy() for a in actions]
    end = core.snapshot(0)
    core.restore(0, snap)
    core.restore(1, snap)
    for a, r in zip(actions, first):
        res = core.step(np.stack([a[0], a[0]]))
        assert res.reward[0] == r[0] == res.reward[1]
    for e in (0, 1):
        again = core.snapshot(e)
        np.testing.assert_array_equal(again.agent_pos, end.agent_pos)
        np.testing.assert_array_equal(again.box_pos, end.box_pos)
        np.testing.assert_array_equal(again.delivered, end.delivered)
        assert again.t == end.t == 10
    assert occupancy_consistent(core)


def _apd(core: BoxPushCore) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    s = core.state()
    return s.agent_pos, s.box_pos, s.delivered


def test_restore_rejects_an_invalid_state_and_keeps_the_copy() -> None:
    rng = np.random.default_rng(4)
    layout, state = random_world(rng, 10, 10, 8, 2)
    core = BoxPushCore(layout, n_envs=1)
    before = core.snapshot(0)
    overlapping = EnvState(agent_pos=np.repeat(state.agent_pos[:1], 8, 0), box_pos=state.box_pos,
                           delivered=state.delivered, last_action=state.last_action, t=0)
    with pytest.raises(BoxPushError, match="agent 1 .* overlaps"):
        core.restore(0, overlapping)
    with pytest.raises(BoxPushError, match="shape"):
        core.restore(0, EnvState(state.agent_pos[:3], state.box_pos, state.delivered, state.last_action, 0))
    np.testing.assert_array_equal(core.snapshot(0).agent_pos, before.agent_pos)
    assert occupancy_consistent(core)


def test_branch_equals_stepping_restored_copies_one_by_one() -> None:
    rng = np.random.default_rng(6)
    for mode in Mode:
        layout, state = random_world(rng, 14, 14, 30, 6)
        core = BoxPushCore(layout, n_envs=2, mode=mode, seed=1)
        live_before = core.state()
        joint = np.concatenate([push_biased_actions(rng, layout.walls, state.agent_pos[None], state.box_pos[None],
                                                    state.delivered[None]) for _ in range(24)])
        out = core.branch(state, joint)
        one = BoxPushCore(layout, n_envs=1, mode=mode)
        for b in range(len(joint)):
            one.restore(0, state)
            res = one.step(joint[b : b + 1])
            s = one.state()
            np.testing.assert_array_equal(out.agent_pos[b], s.agent_pos[0])
            np.testing.assert_array_equal(out.box_pos[b], s.box_pos[0])
            np.testing.assert_array_equal(out.delivered[b], s.delivered[0])
            assert out.reward[b] == res.reward[0]
        live_after = core.state()
        np.testing.assert_array_equal(live_before.agent_pos, live_after.agent_pos)
        np.testing.assert_array_equal(live_before.box_pos, live_after.box_pos)
        assert occupancy_consistent(core)
        grids = core._branches._grids
        assert grids is not None and (grids.occ == core._empty_grid).all()
        assert not grids.agent_cells.any() and not grids.box_cells.any()


# ---------------------------------------------------------------------- counterfactual


def env_vector(box_pos: np.ndarray, delivered: np.ndarray) -> np.ndarray:
    """S_env as floats [..., 3M]: box anchors then delivered flags."""
    return np.concatenate([box_pos.reshape(*box_pos.shape[:-2], -1), delivered], axis=-1).astype(np.float64)


def naive_counterfactual(core: BoxPushCore, state: EnvState, acts: np.ndarray) -> np.ndarray:
    """float [N, 5] by stepping a full copy of the world for every (agent, action)."""
    n = len(acts)
    joint = np.repeat(acts[None], n * NUM_ACTIONS + 1, axis=0)
    for i in range(n):
        joint[1 + i * NUM_ACTIONS : 1 + (i + 1) * NUM_ACTIONS, i] = np.arange(NUM_ACTIONS)
    out = core.branch(state, joint)
    v = env_vector(out.box_pos, out.delivered)
    return np.linalg.norm(v[1:] - v[0], axis=-1).reshape(n, NUM_ACTIONS)


def naive_pairs(core: BoxPushCore, state: EnvState, acts: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    joint = np.repeat(acts[None], 1 + len(pairs) * 25, axis=0)
    grid_i, grid_j = np.meshgrid(np.arange(5), np.arange(5), indexing="ij")
    for p, (i, j) in enumerate(pairs):
        joint[1 + 25 * p : 1 + 25 * (p + 1), i] = grid_i.reshape(-1)
        joint[1 + 25 * p : 1 + 25 * (p + 1), j] = grid_j.reshape(-1)
    out = core.branch(state, joint)
    v = env_vector(out.box_pos, out.delivered)
    return np.linalg.norm(v[1:] - v[0], axis=-1).reshape(len(pairs), 5, 5)


@pytest.mark.parametrize(("h", "w", "n", "m", "trials"), [(8, 8, 8, 3, 80), (10, 10, 16, 5, 60), (12, 12, 45, 8, 40),
                                                          (30, 30, 120, 40, 8), (100, 100, 500, 200, 2)])
def test_local_counterfactual_equals_the_naive_one(h: int, w: int, n: int, m: int, trials: int) -> None:
    rng = np.random.default_rng(h * 7 + n)
    mattered = 0
    for trial in range(trials):
        layout, state = random_world(rng, h, w, n, m, 0.08)
        for mode in Mode:
            core = BoxPushCore(layout, n_envs=1, mode=mode, seed=trial)
            acts = push_biased_actions(rng, layout.walls, state.agent_pos[None], state.box_pos[None],
                                       state.delivered[None], p_push=0.7)[0]
            local = core.counterfactual(state, acts)
            assert local.dtype == np.float32 and local.shape == (n, 5)
            np.testing.assert_allclose(local, naive_counterfactual(core, state, acts), atol=1e-6)
            assert np.all(local[np.arange(n), acts] == 0)
            pairs = neighbour_pairs(state.agent_pos, rng, 40)
            joint = core.counterfactual_pairs(state, acts, pairs)
            np.testing.assert_allclose(joint, naive_pairs(core, state, acts, pairs), atol=1e-6)
            mattered += bool(local.any()) + bool(joint.any())
    # the states must make counterfactuals that matter: in more than one of every eight sweeps
    assert mattered > trials // 2


def test_counterfactual_matches_the_pure_python_reference() -> None:
    rng = np.random.default_rng(21)
    for trial in range(25):
        layout, state = random_world(rng, 9, 9, 14, 3)
        core = BoxPushCore(layout, n_envs=1, mode=Mode.CLOSE)
        world = ref_world(layout, core)
        acts = push_biased_actions(rng, layout.walls, state.agent_pos[None], state.box_pos[None],
                                   state.delivered[None])[0]
        local = core.counterfactual(state, acts)
        args = (world, state.agent_pos.tolist(), state.box_pos.tolist(), state.delivered.tolist(), acts.tolist())
        for i in range(len(acts)):
            for u in range(5):
                assert local[i, u] == pytest.approx(reference_counterfactual(*args, {i: u}), abs=1e-6)


def test_counterfactual_pairs_see_a_coupling_no_single_change_sees() -> None:
    # two pushers below the box both stay: only a joint change to "up" moves the box
    layout = parse_ascii("\n".join(
        ["#########", "#...G...#", "#.......#", "#..BB...#", "#..BB...#", "#..AA...#", "#.......#", "#########"]
    ))
    core = BoxPushCore(layout, n_envs=1)
    state = core.snapshot(0)
    single = core.counterfactual(state, np.array([0, 0]))
    assert np.all(single == 0)
    joint = core.counterfactual_pairs(state, np.array([0, 0]), np.array([[0, 1]]))
    expected = np.zeros((5, 5), dtype=np.float32)
    expected[1, 1] = 1.0
    np.testing.assert_array_equal(joint[0], expected)


def test_counterfactual_input_errors() -> None:
    core = BoxPushCore(parse_ascii(PADDED_MAP))
    state = core.snapshot(0)
    with pytest.raises(BoxPushError, match="shape"):
        core.counterfactual(state, np.zeros((1, 3), dtype=np.int8))
    with pytest.raises(BoxPushError, match="different agents"):
        core.counterfactual_pairs(state, np.zeros(3, dtype=np.int8), np.array([[1, 1]]))
    with pytest.raises(BoxPushError, match="outside"):
        core.counterfactual_pairs(state, np.zeros(3, dtype=np.int8), np.array([[0, 3]]))
    with pytest.raises(BoxPushError, match="EnvState"):
        core.branch("state", np.zeros((2, 3), dtype=np.int8))  # type: ignore[arg-type]


# ---------------------------------------------------------------------- observations


PADDED_MAP = """
########
#A....G#
#.BB...#
#.BB.A.#
#.....A#
########
"""
"""6x8: smaller than the window on both axes. Agents 0 (1, 1), 1 (3, 5), 2 (4, 6); box 0 at (2, 2); goal (1, 6)."""


def test_observation_of_a_map_smaller_than_the_window() -> None:
    layout = parse_ascii(PADDED_MAP)
    core = BoxPushCore(layout, obs_boxes=2)
    assert core.potential[2, 2] == 4  # one push up and three to the right, to anchor (1, 5)
    obs = core.observe()
    assert obs.grid.shape == (1, 3, 7, 11, 11) and obs.grid.dtype == np.uint8
    g = obs.grid[0, 1]  # agent 1 at (3, 5): window rows -2..8, columns 0..10
    walls = np.ones((11, 11), dtype=np.uint8)
    walls[2:8, 0:8] = np.where(layout.walls, 1, 0)  # map rows 0..5 -> window rows 2..7, columns 0..7
    np.testing.assert_array_equal(g[0], walls)
    others = np.zeros((11, 11), dtype=np.uint8)
    others[1 + 2, 1] = 1  # agent 0 at (1, 1)
    others[4 + 2, 6] = 1  # agent 2 at (4, 6); agent 1 itself is not shown
    np.testing.assert_array_equal(g[1], others)
    goals = np.zeros((11, 11), dtype=np.uint8)
    goals[1 + 2, 6] = 1
    np.testing.assert_array_equal(g[2], goals)
    box = np.zeros((11, 11), dtype=np.uint8)
    box[4:6, 2:4] = 1  # anchor (2, 2)
    np.testing.assert_array_equal(g[3], box)
    best = np.zeros((11, 11), dtype=np.uint8)
    best[3:5, 2:4] = 1  # the best next anchor is (1, 2): one push up
    np.testing.assert_array_equal(g[4], best)
    assert not g[5:].any()
    assert obs.box_mask[0].tolist() == [[True, False], [True, False], [True, False]]


NEAREST_MAP = """
###############
#.............#
#.BB.......BB.#
#.BB.......BB.#
#.............#
#......A......#
#.............#
#.BB..........#
#.BB.......G..#
#.............#
#.............#
#.............#
#..BB.........#
#..BB.........#
#.............#
###############
"""
"""Agent (5, 7); boxes 0 (2, 2), 1 (2, 11) and 2 (7, 2) all at Chebyshev distance 4;
box 3 (12, 3) outside the window."""


def test_observation_keeps_the_nearest_boxes_with_ties_by_id() -> None:
    core = BoxPushCore(parse_ascii(NEAREST_MAP), obs_boxes=2)
    obs = core.observe()
    g = obs.grid[0, 0]
    assert obs.box_mask[0, 0].tolist() == [True, True]
    assert g[3, 2:4, 0:2].all() and g[3].sum() == 4  # slot 0: box 0 at window (2 - 5 + 5, 2 - 7 + 5) = (2, 0)
    assert g[5, 2:4, 9:11].all() and g[5].sum() == 4  # slot 1: box 1 at window (2, 9)


def test_observation_drops_boxes_outside_the_window_and_delivered_boxes() -> None:
    layout = parse_ascii(NEAREST_MAP)
    core = BoxPushCore(layout, obs_boxes=4)
    obs = core.observe()
    assert obs.box_mask[0, 0].tolist() == [True, True, True, False]
    state = core.snapshot(0)
    delivered = state.delivered.copy()
    delivered[0] = True
    core.restore(0, EnvState(state.agent_pos, state.box_pos, delivered, state.last_action, 0))
    obs = core.observe()
    assert obs.box_mask[0, 0].tolist() == [True, True, False, False]
    assert obs.grid[0, 0, 3, 2:4, 9:11].all()  # slot 0 now holds box 1


def test_far_boxes_fill_the_free_slots_clamped_onto_the_window_edge() -> None:
    layout = parse_ascii(NEAREST_MAP)
    near = BoxPushCore(layout, obs_boxes=4).observe()
    obs = BoxPushCore(layout, obs_boxes=4, far_boxes=True).observe()
    assert obs.box_mask[0, 0].tolist() == [True, True, True, True]
    np.testing.assert_array_equal(obs.grid[0, 0, :9], near.grid[0, 0, :9])  # the boxes in view are drawn as before
    g = obs.grid[0, 0]
    # box 3 at anchor (12, 3), beyond the window's bottom edge: clamped to window rows 9-10, columns 1-2
    assert g[9, 9:11, 1:3].all() and g[9].sum() == 4
    assert BoxPushCore(layout, far_boxes=True).far_boxes and not BoxPushCore(layout).far_boxes
    with pytest.raises(BoxPushError, match="far_boxes"):
        BoxPushCore(layout, far_boxes=1)  # type: ignore[arg-type]


def test_observe_into_a_preallocated_buffer() -> None:
    core = BoxPushCore(parse_ascii(PADDED_MAP), n_envs=3)
    fresh = core.observe()
    buf = core.observe(out=type(fresh)(np.zeros_like(fresh.grid), np.zeros_like(fresh.box_mask)))
    np.testing.assert_array_equal(buf.grid, fresh.grid)
    with pytest.raises(BoxPushError, match="observe"):
        core.observe(out=type(fresh)(fresh.grid[:, :1], fresh.box_mask))


# ---------------------------------------------------------------------- bad input, placement


def test_actions_are_validated() -> None:
    core = BoxPushCore(parse_ascii(PADDED_MAP), n_envs=2)
    with pytest.raises(BoxPushError, match=r"shape \(2, 3\)"):
        core.step(np.zeros((2, 2), dtype=np.int8))
    with pytest.raises(BoxPushError, match="dtype float64"):
        core.step(np.zeros((2, 3)))
    with pytest.raises(BoxPushError, match="dtype bool"):
        core.step(np.zeros((2, 3), dtype=bool))
    with pytest.raises(BoxPushError, match=r"action 5 at index \(1, 2\) is out of range"):
        core.step(np.array([[0, 0, 0], [0, 0, 5]], dtype=np.int8))
    with pytest.raises(BoxPushError, match="action -1 at index"):
        core.step(np.array([[0, -1, 0], [0, 0, 0]]))
    with pytest.raises(BoxPushError, match="action 256"):
        core.step(np.array([[0, 0, 0], [256, 0, 0]]))  # would wrap to 0 in int8
    assert core.steps.tolist() == [0, 0], "a rejected step must not change anything"
    core.step([[1, 2, 3], [4, 0, 0]])  # plain lists are fine
    assert core.steps.tolist() == [1, 1]


def test_constructor_errors_name_the_problem() -> None:
    layout = parse_ascii(PADDED_MAP)
    with pytest.raises(BoxPushError, match="mode"):
        BoxPushCore(layout, mode="closest")
    with pytest.raises(BoxPushError, match="n_envs"):
        BoxPushCore(layout, n_envs=0)
    with pytest.raises(BoxPushError, match="seed"):
        BoxPushCore(layout, seed=-1)
    assert BoxPushCore(layout, mode="normal").mode is Mode.NORMAL


def test_sample_placement_gives_valid_starts_and_rejects_overfull_maps() -> None:
    rng = np.random.default_rng(9)
    walls = random_walls(rng, 20, 20, 0.05)
    goal = np.argwhere(~walls)[:1]
    layout = Layout(walls=walls, goals=goal, n_agents=30, n_boxes=8)
    potential = box_potential(walls, layout.goal_mask)
    for _ in range(20):
        agents, boxes = sample_placement(layout, potential, rng)
        assert agents.dtype == boxes.dtype == np.int16
        assert agents.shape == (30, 2) and boxes.shape == (8, 2)
        pot = potential[boxes[:, 0], boxes[:, 1]]
        assert np.all((pot > 0) & (pot < UNREACHABLE))
        core_check = BoxPushCore(Layout(walls=walls, goals=goal, n_agents=30, n_boxes=8, agents=agents, boxes=boxes))
        check_invariants(core_check)
    with pytest.raises(BoxPushError, match="more boxes or agents than fit"):
        sample_placement(Layout(walls=walls, goals=goal, n_agents=1, n_boxes=200), potential, rng)
    with pytest.raises(BoxPushError, match="more boxes or agents than fit"):
        sample_placement(Layout(walls=walls, goals=goal, n_agents=400, n_boxes=1), potential, rng)


def test_crowded_resets_fall_back_to_full_permutations_and_stay_valid() -> None:
    # 8x8 open interior: 36 floor cells, one box (4 cells), 31 of the 32 free cells taken by agents,
    # so drawing cells with replacement rarely fills up and the core falls back to permutations
    walls = np.ones((8, 8), dtype=bool)
    walls[1:7, 1:7] = False
    layout = Layout(walls=walls, goals=np.array([[1, 1]]), n_agents=31, n_boxes=1)
    a = BoxPushCore(layout, n_envs=6, seed=3)
    b = BoxPushCore(layout, n_envs=6, seed=3)
    for _ in range(3):
        check_invariants(a)
        np.testing.assert_array_equal(a.state().agent_pos, b.state().agent_pos)
        a.reset()
        b.reset()
    with pytest.raises(BoxPushError, match="env_ids"):
        a.reset(env_ids=[6])
    with pytest.raises(BoxPushError, match="more boxes or agents than fit"):
        BoxPushCore(Layout(walls=walls, goals=np.array([[1, 1]]), n_agents=33, n_boxes=1))
