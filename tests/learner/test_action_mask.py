"""Available actions: moves into walls are masked out of the actor and the critic's max; nothing else is."""

from __future__ import annotations

import numpy as np
import torch

from env_server.core import BoxPushCore
from env_server.scenarios import build_layout, scenario_from_ascii
from learner.config import GroupingConfig, GroupingMode, ModelConfig
from learner.networks.action_mask import collision_free, mask_logits, wall_moves_allowed
from learner.networks.actor import SequentialActor, action_log_prob
from learner.policy import Policy

# Agent 0 in the top-left corner (walls up and left), agent 1 below a box and beside agent 0's column.
CORNER = """
#######
#A....#
#A.BB.#
#..BB.#
#...G.#
#######
"""
MODEL = ModelConfig(embed_dim=16, num_heads=2, env_cnn_channels=(4, 8), box_cnn_channels=(4, 8), mixer_hidden=8,
                    state_dim=16, scoring_hidden=8)


def _reference(grid: np.ndarray) -> np.ndarray:
    """The slow rule: a move is unavailable when the cell it enters is a wall in the agent's own window."""
    out = np.ones((grid.shape[0], 5), bool)
    for b in range(grid.shape[0]):
        for a, (dr, dc) in enumerate([(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)]):
            out[b, a] = grid[b, 0, 5 + dr, 5 + dc] == 0
    return out


def _observation() -> np.ndarray:
    core = BoxPushCore(build_layout(scenario_from_ascii(CORNER, "close", 10)), n_envs=1, mode="close", max_steps=10)
    return core.observe().grid[0]  # [N, C, 11, 11]


def test_walls_are_masked_and_boxes_and_agents_are_not() -> None:
    grid = _observation()
    allowed = wall_moves_allowed(torch.from_numpy(grid)).numpy()
    # agent 0 at (1, 1): stay, down (agent 1 there: still allowed), right; up and left are walls
    assert allowed[0].tolist() == [True, False, True, False, True]
    # agent 1 at (2, 1): up (agent 0), down, right (the box's column 3 is two cells away: floor) allowed, left wall
    assert allowed[1].tolist() == [True, True, True, False, True]
    np.testing.assert_array_equal(allowed, _reference(grid))
    rng = np.random.default_rng(0)
    noisy = rng.integers(0, 2, size=(64, grid.shape[1], 11, 11)).astype(np.uint8)
    np.testing.assert_array_equal(wall_moves_allowed(torch.from_numpy(noisy)).numpy(), _reference(noisy))


def test_masked_logits_have_zero_probability_and_finite_entropy() -> None:
    logits = torch.tensor([[5.0, 1.0, 0.0, -1.0, 2.0]])
    allowed = torch.tensor([[True, False, True, False, True]])
    masked = mask_logits(logits, allowed)
    p = torch.softmax(masked, -1)
    assert torch.all(p[~allowed] == 0) and torch.isclose(p.sum(), torch.tensor(1.0))
    log_p = torch.log_softmax(masked, -1)
    entropy = -(p * log_p).sum()
    assert torch.isfinite(entropy) and entropy > 0
    assert mask_logits(logits, None) is logits


def test_a_policy_biased_into_the_wall_never_walks_into_it() -> None:
    grid = _observation()
    agent_pos = np.array([[[1, 1], [2, 1]]])
    box_mask = np.ones((1, 2, MODEL.obs_boxes), bool)
    box_mask[..., 1:] = False
    for mask_walls, expect_up in ((True, False), (False, True)):
        config = ModelConfig(**{**MODEL.__dict__, "mask_wall_moves": mask_walls})
        policy = Policy(config, GroupingConfig(mode=GroupingMode.SINGLE), seed=0)
        with torch.no_grad():
            policy.actor.head.bias.copy_(torch.tensor([0.0, 50.0, 0.0, 0.0, 0.0]))  # "up" above all else
        out = policy.act(grid[None], box_mask, agent_pos, greedy=True, with_values=False)
        assert (out.actions[0, 0] == 1) == expect_up  # agent 0 has a wall above it
        assert out.actions[0, 1] == 1  # agent 1 may move up (into agent 0: not a wall)


def _collision_reference(positions: np.ndarray, actions: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The slow rule: m's move is out when it enters the cell an earlier moving member enters, or swaps with it."""
    deltas = [(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)]
    g_count, k = actions.shape
    out = np.ones((g_count, k, 5), bool)
    for g in range(g_count):
        for m in range(k):
            for a in range(1, 5):
                t = (positions[g, m, 0] + deltas[a][0], positions[g, m, 1] + deltas[a][1])
                for j in range(m):
                    if not mask[g, j] or actions[g, j] == 0:
                        continue
                    tj = (positions[g, j, 0] + deltas[actions[g, j]][0], positions[g, j, 1] + deltas[actions[g, j]][1])
                    if t == tj or (t == tuple(positions[g, j]) and tj == tuple(positions[g, m])):
                        out[g, m, a] = False
    return out


def test_collision_free_matches_the_slow_rule() -> None:
    rng = np.random.default_rng(0)
    positions = rng.integers(0, 4, size=(300, 4, 2))  # a small board: many shared targets
    actions = rng.integers(0, 5, size=(300, 4))
    mask = rng.random((300, 4)) < 0.8
    got = collision_free(torch.from_numpy(positions), torch.from_numpy(actions), torch.from_numpy(mask))
    want = _collision_reference(positions, actions, mask)
    assert np.array_equal(got.numpy(), want) and (~want).any()
    for m in range(4):  # one position at a time, as the decoder asks: the same rows
        one = collision_free(torch.from_numpy(positions), torch.from_numpy(actions), torch.from_numpy(mask), at=m)
        assert torch.equal(one, got[:, m])


def test_a_follower_may_not_walk_into_the_leaders_target_nor_swap_with_it() -> None:
    # the measured deadlock: agents at (8, 4) and (7, 5); the leader steps right into (8, 5), the follower's
    # step down would enter (8, 5) too
    positions = torch.tensor([[[8, 4], [7, 5]]])
    free = collision_free(positions, torch.tensor([[4, 0]]), torch.ones(1, 2, dtype=torch.bool))
    assert free[0, 0].all() and free[0, 1].tolist() == [True, True, False, True, True]
    swap = collision_free(torch.tensor([[[3, 3], [3, 4]]]), torch.tensor([[4, 0]]), torch.ones(1, 2, dtype=torch.bool))
    assert swap[0, 1].tolist() == [True, True, True, False, True]  # left into the leader's cell while it comes right
    staying = collision_free(positions, torch.tensor([[0, 0]]), torch.ones(1, 2, dtype=torch.bool))
    assert staying.all()  # a leader that stays blocks nothing here (the world handles moves into occupied cells)


def test_the_decoder_never_chooses_a_collision_and_learning_sees_the_same_mask() -> None:
    torch.manual_seed(0)
    actor = SequentialActor(MODEL)
    g, k = 400, 3
    memory = torch.randn(g, k, MODEL.embed_dim)
    mask = torch.ones(g, k, dtype=torch.bool)
    mask[::4, 2] = False
    positions = torch.randint(0, 3, (g, k, 2))
    with torch.no_grad():
        out = actor.act(memory, mask, greedy=False, generator=torch.Generator().manual_seed(1), positions=positions)
        free = collision_free(positions, out.actions, mask)
        chosen_ok = free.gather(-1, out.actions[..., None])[..., 0] | ~mask
        assert chosen_ok.all()
        plain = actor.act(memory, mask, greedy=False, generator=torch.Generator().manual_seed(1))
        plain_ok = collision_free(positions, plain.actions, mask).gather(-1, plain.actions[..., None])[..., 0] | ~mask
        assert not plain_ok.all()  # without the mask the same draws do collide
        logits = actor(memory, mask, out.actions, positions=positions)
        teacher = action_log_prob(logits, out.actions) * mask
        assert torch.allclose(teacher, out.log_prob, atol=1e-5)
