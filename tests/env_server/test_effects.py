"""Effect sets (EffectSweep, BoxPushCore.counterfactual_sweep) against stepping a full branch per deviation."""

from __future__ import annotations

import numpy as np
import pytest

from env_server.ascii_map import parse_ascii
from env_server.constants import NUM_ACTIONS, Mode
from env_server.core import BoxPushCore, EnvState
from env_server.effects import MAX_EFFECT_BOXES, EffectSweep
from env_server.errors import BoxPushError
from tests.env_server.random_worlds import neighbour_pairs, push_biased_actions, random_world


def as_mask(padded: np.ndarray, n_boxes: int) -> np.ndarray:
    """bool [..., M] from a padded id array [..., K], checking its format: ids ascending, then -1 padding."""
    real = padded >= 0
    assert np.all(real[..., 1:] <= real[..., :-1]), "padding must follow the ids"
    both = real[..., 1:] & real[..., :-1]
    assert np.all(padded[..., 1:][both] > padded[..., :-1][both]), "ids must be ascending and unique"
    assert np.all(padded < n_boxes)
    mask = np.zeros((*padded.shape[:-1], n_boxes + 1), dtype=bool)
    np.put_along_axis(mask, np.where(real, padded, n_boxes).astype(np.int64), True, axis=-1)
    return mask[..., :n_boxes]


def changed(out_pos: np.ndarray, out_del: np.ndarray) -> np.ndarray:
    """bool [B-1, M]: boxes whose anchor or delivered flag differs from branch 0 (the baseline)."""
    return np.any(out_pos[1:] != out_pos[0], axis=-1) | (out_del[1:] != out_del[0])


def naive_single(core: BoxPushCore, state: EnvState, acts: np.ndarray) -> np.ndarray:
    """bool [N, 5, M] by stepping a full copy of the world for every (agent, action)."""
    n = len(acts)
    joint = np.repeat(acts[None], n * NUM_ACTIONS + 1, axis=0)
    for i in range(n):
        joint[1 + i * NUM_ACTIONS : 1 + (i + 1) * NUM_ACTIONS, i] = np.arange(NUM_ACTIONS)
    out = core.branch(state, joint)
    return changed(out.box_pos, out.delivered).reshape(n, NUM_ACTIONS, -1)


def naive_pairs(core: BoxPushCore, state: EnvState, acts: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """bool [P, 5, 5, M] by stepping a full copy for every joint deviation."""
    joint = np.repeat(acts[None], 1 + len(pairs) * 25, axis=0)
    for p, (i, j) in enumerate(pairs):
        for u in range(5):
            for w in range(5):
                joint[1 + 25 * p + 5 * u + w, i] = u
                joint[1 + 25 * p + 5 * u + w, j] = w
    out = core.branch(state, joint)
    return changed(out.box_pos, out.delivered).reshape(len(pairs), 5, 5, -1)


@pytest.mark.parametrize(("h", "w", "n", "m", "trials"), [(8, 8, 16, 3, 15), (12, 12, 45, 8, 8),
                                                          (30, 30, 120, 40, 3), (100, 100, 500, 200, 1)])
def test_effects_equal_the_naive_branches(h: int, w: int, n: int, m: int, trials: int) -> None:
    rng = np.random.default_rng(h * 11 + n)
    nonempty = 0
    for trial in range(trials):
        layout, state = random_world(rng, h, w, n, m, 0.08)
        for mode in Mode:
            core = BoxPushCore(layout, n_envs=1, mode=mode, seed=trial)
            sweep = EffectSweep(layout, mode)
            acts = push_biased_actions(rng, layout.walls, state.agent_pos[None], state.box_pos[None],
                                       state.delivered[None], p_push=0.8)[0]
            single = sweep.single(state, acts)
            assert single.dtype == np.int32 and single.shape[:2] == (n, 5) and 1 <= single.shape[2] <= MAX_EFFECT_BOXES
            local = as_mask(single, m)
            np.testing.assert_array_equal(local, naive_single(core, state, acts))
            # the sets agree with the distance of core.counterfactual: nonzero exactly where a box changes
            delta = core.counterfactual(state, acts)
            np.testing.assert_array_equal(delta > 0, local.any(-1))
            pairs = neighbour_pairs(state.agent_pos, rng, 30)
            joint = sweep.pairs(state, acts, pairs)
            assert joint.shape[:3] == (len(pairs), 5, 5)
            np.testing.assert_array_equal(as_mask(joint, m), naive_pairs(core, state, acts, pairs))
            both_single, both_joint = sweep.sweep(state, acts, pairs)
            np.testing.assert_array_equal(as_mask(both_single, m), local)
            np.testing.assert_array_equal(as_mask(both_joint, m), as_mask(joint, m))
            # the core's one-pass sweep (the probe's call): the same sets and the same distances
            one = core.counterfactual_sweep(state, acts, pairs)
            np.testing.assert_array_equal(one.delta, delta)
            np.testing.assert_array_equal(as_mask(one.single, m), local)
            np.testing.assert_array_equal(as_mask(one.joint, m), as_mask(joint, m))
            nonempty += int(local.any(-1).sum()) + int((joint[..., 0] >= 0).sum())
    assert nonempty > trials  # the states must make effects that matter


def test_two_pushers_standing_still_change_their_box_only_jointly() -> None:
    layout = parse_ascii("\n".join(["#########", "#...G...#", "#.......#", "#..BB...#", "#..BB...#",
                                    "#..AA...#", "#.......#", "#########"]))
    sweep = EffectSweep(layout, Mode.CLOSE)
    state = BoxPushCore(layout).snapshot(0)
    single, joint = sweep.sweep(state, np.array([0, 0]), np.array([[0, 1]]))
    assert np.all(single == -1)
    expected = np.full((5, 5), -1)
    expected[1, 1] = 0  # both push up: box 0 moves
    np.testing.assert_array_equal(joint[0, :, :, 0], expected)
    # in normal mode one pusher is enough: each single "up" moves the box
    normal = EffectSweep(layout, Mode.NORMAL).single(state, np.array([0, 0]))
    expected_normal = np.zeros((2, 5, 1), dtype=bool)
    expected_normal[:, 1, 0] = True
    np.testing.assert_array_equal(as_mask(normal, 1), expected_normal)


SANDWICH = """
##########
#........#
#.BBABB..#
#.BB.BB..#
#........#
#...G....#
##########
"""
"""Normal mode: agent 0 between box 0 (left) and box 1 (right), both free to move away from it."""

CONFLICT = """
###########
#.........#
#ABB.BBA..#
#ABB.BBA..#
#.........#
#....G....#
###########
"""
"""Close mode: box 0 pushed right by agents 0, 2 and box 1 pushed left by agents 1, 3 into one column."""


def test_one_deviation_can_change_several_boxes_and_free_a_contested_cell() -> None:
    layout = parse_ascii(SANDWICH)
    sweep = EffectSweep(layout, Mode.NORMAL)
    core = BoxPushCore(layout, mode=Mode.NORMAL)
    state = core.snapshot(0)
    single = sweep.single(state, np.array([4]))  # pushes box 1 right
    np.testing.assert_array_equal(single[0], [[1, -1], [1, -1], [1, -1], [0, 1], [-1, -1]])
    np.testing.assert_array_equal(as_mask(single, 2), naive_single(core, state, np.array([4])))

    layout = parse_ascii(CONFLICT)
    sweep = EffectSweep(layout, Mode.CLOSE)
    core = BoxPushCore(layout, mode=Mode.CLOSE)
    state = core.snapshot(0)
    acts = np.array([4, 3, 4, 3])  # both boxes claim column 4: neither moves
    single = sweep.single(state, acts)
    expected = np.zeros((4, 5, 2), dtype=bool)
    expected[[0, 2], :, 1] = True  # a left pusher gives up: box 1 moves into the freed column
    expected[[1, 3], :, 0] = True
    expected[np.arange(4), acts] = False
    np.testing.assert_array_equal(as_mask(single, 2), expected)
    pairs = np.array([[0, 1], [0, 2], [1, 3]])
    joint = sweep.pairs(state, acts, pairs)
    np.testing.assert_array_equal(as_mask(joint, 2), naive_pairs(core, state, acts, pairs))
    assert as_mask(joint, 2)[0, 0, 0].tolist() == [False, False]  # both sides give up: nothing moves


def test_bad_input_is_rejected_and_leaves_the_sweep_usable() -> None:
    layout = parse_ascii("\n".join(["#######", "#.A.G.#", "#.BB..#", "#.BB..#", "#..A..#", "#######"]))
    sweep = EffectSweep(layout, "close")
    state = BoxPushCore(layout).snapshot(0)
    with pytest.raises(BoxPushError, match="shape"):
        sweep.single(state, np.zeros(3, dtype=np.int8))
    with pytest.raises(BoxPushError, match="out of range"):
        sweep.single(state, np.array([0, 7]))
    with pytest.raises(BoxPushError, match="different agents"):
        sweep.pairs(state, np.array([0, 0]), np.array([[1, 1]]))
    with pytest.raises(BoxPushError, match="outside"):
        sweep.pairs(state, np.array([0, 0]), np.array([[0, 2]]))
    overlapping = EnvState(agent_pos=np.array([[2, 2], [4, 3]], dtype=np.int16), box_pos=state.box_pos,
                           delivered=state.delivered, last_action=state.last_action, t=0)
    with pytest.raises(BoxPushError, match="agent 0"):
        sweep.single(overlapping, np.array([0, 0]))
    with pytest.raises(BoxPushError, match="mode"):
        EffectSweep(layout, "sideways")
    # the grid was restored: a valid call after the errors still works
    assert np.all(sweep.single(state, np.array([0, 1])) == -1)
