"""learner.sequences: the memory trained along windows of consecutive steps (``learner.sequence_length``), against
hand-made layouts, a one-agent-at-a-time reference of the scan, and batches of the world."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from env_server.scenarios import get_scenario
from learner.batch import TrajectoryBatch
from learner.agent_nets import agent_encodings
from learner.baseline_config import MappoConfig
from learner.config import GroupingConfig, GroupingMode, LossConfig, ModelConfig
from learner.networks.actor import action_log_prob
from learner.mappo import MappoLearner
from learner.policy import Policy
from learner.rows import StateRows, forward
from learner.sequences import episode_starts, minibatch_rows, scan_memory, window_batch, window_rows
from learner.train_config import LearnerConfig
from learner.update import Learner
from tests.learner.world_batches import WorldRollout

MODEL = ModelConfig(embed_dim=16, num_heads=2, env_cnn_channels=(4, 8), box_cnn_channels=(4, 8), mixer_hidden=8,
                    state_dim=16, scoring_hidden=8, recurrent=True, last_action=True)
GROUPING = GroupingConfig(mode=GroupingMode.DISTANCE)


def _opened(policy: Policy) -> Policy:
    """The memory's gate and the previous action's embedding moved off zero (as training moves them)."""
    with torch.no_grad():
        assert policy.recurrent is not None and policy.last_action is not None
        policy.recurrent.gate.fill_(1.0)
        policy.last_action.embed.weight.normal_(generator=torch.Generator().manual_seed(1))
    return policy


def test_episode_starts_follow_the_ends_of_the_transitions() -> None:
    terminated = np.array([[0, 0], [1, 0], [0, 0]], bool)  # [T = 3, E = 2]
    truncated = np.array([[0, 1], [0, 0], [0, 0]], bool)
    assert episode_starts(terminated, truncated).tolist() == [[False, False], [False, True], [True, False],
                                                               [False, False]]


def test_windows_tile_the_batch_and_are_laid_out_time_major() -> None:
    windows = window_rows(steps=4, n_envs=2, length=2)  # rows t * 2 + e
    assert windows.tolist() == [[0, 2], [1, 3], [4, 6], [5, 7]]
    assert window_batch(windows[[0, 3]]).tolist() == [0, 5, 2, 7]  # step 0 of both windows, then step 1
    assert sorted(windows.reshape(-1).tolist()) == list(range(8))
    with pytest.raises(ValueError, match="windows of 3 steps do not tile 4 steps"):
        window_rows(4, 2, 3)


def test_minibatches_cover_the_rows_once_as_rows_or_as_whole_windows() -> None:
    rows = minibatch_rows(np.random.default_rng(0), steps=4, n_envs=3, minibatches=2)
    expected = np.array_split(np.random.default_rng(0).permutation(12), 2)  # the draws of the row-wise learner
    assert [r.tolist() for r in rows] == [sorted(e.tolist()) for e in expected]
    parts = minibatch_rows(np.random.default_rng(0), steps=4, n_envs=3, minibatches=2, length=2)
    assert sorted(np.concatenate(parts).tolist()) == list(range(12)) and [len(p) for p in parts] == [6, 6]
    windows = {tuple(w) for w in window_rows(4, 3, 2).tolist()}
    for part in parts:  # time-major [L, C]: column c is one window
        assert all(tuple(col) in windows for col in part.reshape(2, -1).T.tolist())


def _reference_scan(policy: Policy, codes: torch.Tensor, stored: torch.Tensor, agent: torch.Tensor,
                    starts: torch.Tensor) -> torch.Tensor:
    """One agent and one step at a time: the memory carried by hand, the stored state at step 0 and at starts."""
    size = policy.memory_size
    length, n_agents = codes.shape[:2]
    out = torch.zeros(length, n_agents, codes.shape[-1])
    for m in range(n_agents):
        memory = stored[0, m, :size]
        for k in range(length):
            if k and bool(starts[k, m]):
                memory = stored[k, m, :size]
            state = torch.cat([memory, stored[k, m, size:]])
            token, after = policy.tokens(codes[k, m][None], state[None], agent[k, m][None])
            out[k, m], memory = token[0], after[0, :size]
    return out


def test_the_scan_equals_the_memory_carried_by_hand() -> None:
    policy = _opened(Policy(MODEL, GROUPING, seed=0))
    gen = torch.Generator().manual_seed(0)
    length, n_agents, d = 5, 3, MODEL.embed_dim
    codes = torch.randn(length, n_agents, d, generator=gen)
    stored = torch.cat([torch.randn(length, n_agents, d, generator=gen),
                        torch.eye(5)[torch.randint(0, 5, (length, n_agents), generator=gen)]], dim=-1)
    agent = torch.arange(n_agents).repeat(length, 1)
    starts = torch.zeros(length, n_agents, dtype=torch.bool)
    starts[2, 1] = starts[4, 0] = True
    with torch.no_grad():
        tokens, read, left = scan_memory(policy.tokens, policy.memory_size, codes, stored, agent, starts)
        torch.testing.assert_close(tokens, _reference_scan(policy, codes, stored, agent, starts))
    # Each step reads what its predecessor left, except at step 0 and at an episode's start; the previous
    # action's columns are always the stored ones.
    size = policy.memory_size
    torch.testing.assert_close(read[1:, :, :size][~starts[1:]], left[:-1, :, :size][~starts[1:]])
    torch.testing.assert_close(read[starts][:, :size], stored[starts][:, :size])
    torch.testing.assert_close(read[:, :, size:], stored[:, :, size:])
    torch.testing.assert_close(read[0], stored[0])


def test_the_gradient_runs_back_along_the_window_and_stops_at_an_episode_start() -> None:
    policy = _opened(Policy(MODEL, GROUPING, seed=0))
    length, n_agents, d = 4, 2, MODEL.embed_dim
    codes = torch.randn(length, n_agents, d, generator=torch.Generator().manual_seed(0), requires_grad=True)
    stored = torch.zeros(length, n_agents, policy.recurrent_size)
    starts = torch.zeros(length, n_agents, dtype=torch.bool)
    starts[2, 1] = True  # agent 1's episode starts at step 2
    tokens, _, _ = scan_memory(policy.tokens, policy.memory_size, codes, stored, torch.zeros(length, n_agents,
                                                                                              dtype=torch.long), starts)
    tokens[3].sum().backward()
    grad = codes.grad.abs().sum(-1)  # [L, M]
    assert (grad[:, 0] > 0).all()  # agent 0: every earlier step reaches step 3
    assert (grad[2:, 1] > 0).all() and (grad[:2, 1] == 0).all()  # agent 1: not across its episode's start


def _world_batch(steps: int = 8, n_envs: int = 3) -> tuple[WorldRollout, TrajectoryBatch]:
    """A batch that starts inside episodes (from carried states) and holds episode ends: 5-step episodes."""
    scenario = dataclasses.replace(get_scenario("close-1b2a-10"), max_steps=5)
    world = WorldRollout(MODEL, GROUPING, scenario, n_envs=n_envs, steps=steps, seed=3)
    _opened(world.policy)
    world.next_batch()
    batch = world.next_batch()
    assert batch.final.count and batch.truncated.any()
    return world, batch


def test_refreshing_with_the_behaviour_weights_gives_back_the_stored_states() -> None:
    world, batch = _world_batch()
    data = StateRows.of(batch, prepare=world.policy.prepare)
    fresh = data.refreshed(world.policy, batch.steps, batch.final.step, batch.final.env)
    torch.testing.assert_close(fresh.recurrent, data.recurrent, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(fresh.obs.recurrent, data.obs.recurrent, rtol=1e-5, atol=1e-5)


def test_refreshing_with_other_weights_reruns_the_memory_from_row_zero() -> None:
    world, batch = _world_batch()
    other = _opened(Policy(MODEL, GROUPING, seed=9))
    data = StateRows.of(batch, prepare=other.prepare)
    fresh = data.refreshed(other, batch.steps, batch.final.step, batch.final.env)
    size, n_envs = other.memory_size, batch.n_envs
    assert torch.equal(fresh.recurrent[:n_envs], data.recurrent[:n_envs])  # row 0: the stored state
    assert not torch.allclose(fresh.recurrent[n_envs:, :, :size], data.recurrent[n_envs:, :, :size])
    assert torch.equal(fresh.recurrent[..., size:], data.recurrent[..., size:])  # the previous actions: facts
    # Row-wise, each row's refreshed memory is what the current weights make of the row before (within episodes).
    rows = np.arange(batch.steps * n_envs)
    with torch.no_grad():
        obs = fresh.obs.take(fresh.tensor(fresh.agent_ids(rows)))
        codes = other.obs_encoder.encode(obs.patches, obs.box_mask)
        _, after = other.tokens(codes, obs.recurrent, obs.agent)
    after = after.reshape(batch.steps, n_envs, batch.n_agents, -1)[..., :size]
    inside = ~(batch.terminated | batch.truncated)  # [T, E]: row t + 1 continues row t's episode
    torch.testing.assert_close(fresh.recurrent[n_envs:(batch.steps + 1) * n_envs, :, :size]
                               .reshape(batch.steps, n_envs, batch.n_agents, size)[inside], after[inside])
    # A new episode starts from the stored (zero) state; a truncated episode's final state holds what its last
    # row left.
    starts = ~inside  # [T, E]: row t + 1 starts an episode
    assert (fresh.recurrent[n_envs:(batch.steps + 1) * n_envs].reshape(batch.steps, n_envs, batch.n_agents, -1)
            [starts][..., :size] == 0).all()
    final = fresh.recurrent[(batch.steps + 1) * n_envs:]  # [F, N, Dr]
    torch.testing.assert_close(final[..., :size], after[batch.final.step, batch.final.env])


def test_a_window_pass_equals_the_row_wise_pass_on_refreshed_states() -> None:
    world, batch = _world_batch()
    policy = _opened(Policy(MODEL, GROUPING, seed=9))
    data = StateRows.of(batch, prepare=policy.prepare).refreshed(policy, batch.steps, batch.final.step,
                                                                 batch.final.env)
    actions = data.tensor(batch.actions.reshape(-1).astype(np.int64))
    rows = window_batch(window_rows(batch.steps, batch.n_envs, 4)[[0, 2, 5]])
    with torch.no_grad():
        window = forward(policy, data, rows, actions[data.tensor(data.agent_ids(rows))], sequence=4)
        single = forward(policy, data, rows, actions[data.tensor(data.agent_ids(rows))])
    torch.testing.assert_close(action_log_prob(window.logits, window.actions)[window.mask],
                               action_log_prob(single.logits, single.actions)[single.mask], rtol=1e-4, atol=1e-5)


def test_a_learner_trains_on_windows_and_moves_the_memory() -> None:
    world, batch = _world_batch()
    policy = Policy(MODEL, GROUPING, seed=0)
    learner = Learner(policy, LearnerConfig(sequence_length=4, minibatches=2, replay_batches=0, replay_steps=0,
                                            precision="fp32"), LossConfig(), seed=0)
    before = {k: v.clone() for k, v in policy.recurrent.state_dict().items()}
    stats = learner.update(batch)
    assert not stats.dropped and np.isfinite(list(stats.losses.values())).all()
    assert any(not torch.equal(before[k], v) for k, v in policy.recurrent.state_dict().items())


# ---------------------------------------------------------------- the baselines' per-agent networks (MAPPO chunks)

NONE = GroupingConfig(mode=GroupingMode.NONE)


def test_a_per_agent_sequence_carries_the_memory_as_the_rollout_did() -> None:
    world, batch = _world_batch()
    policy = _opened(Policy(MODEL, NONE, seed=4))
    data = StateRows.of(batch)
    rows = window_batch(window_rows(batch.steps, batch.n_envs, 4)[[1, 4]])  # [L = 4, C = 2]
    rows_t = data.tensor(rows)
    grid, box_mask = data.grid[rows_t].flatten(0, 1), data.box_mask[rows_t].flatten(0, 1)
    stored, agent = data.recurrent[rows_t].flatten(0, 1), torch.arange(batch.n_agents).repeat(len(rows))
    starts = data.episode_start[rows_t].repeat_interleave(batch.n_agents)
    with torch.no_grad():
        encoded, _, left = agent_encodings(policy, grid, box_mask, stored, agent, starts, sequence=4)
        # By hand: one step at a time, each step from what the one before left unless its episode starts.
        memory, size, by_hand = stored[: 2 * batch.n_agents], policy.memory_size, []
        for k in range(4):
            part = slice(k * 2 * batch.n_agents, (k + 1) * 2 * batch.n_agents)
            state = stored[part].clone()
            if k:
                keep = ~starts[part]
                state[keep, :size] = memory[keep, :size]
            step, _, memory = agent_encodings(policy, grid[part], box_mask[part], state, agent[part])
            by_hand.append(step)
    torch.testing.assert_close(encoded, torch.cat(by_hand))
    assert left.shape == stored.shape
    with pytest.raises(ValueError, match="a sequence needs its episode starts"):
        agent_encodings(policy, grid, box_mask, stored, agent, sequence=4)


@pytest.mark.parametrize("centralised", [True, False])
def test_mappo_trains_its_memory_on_chunks(centralised: bool) -> None:
    world = WorldRollout(MODEL, NONE, dataclasses.replace(get_scenario("close-1b2a-10"), max_steps=5), n_envs=3,
                         steps=8, seed=3)
    learner = MappoLearner(Policy(MODEL, NONE, seed=0), MappoConfig(ppo_epochs=2, minibatches=2, chunk_length=4),
                           seed=1, centralised=centralised)
    world.set_weights(learner.weights())
    batch = world.next_batch()
    before = {k: v.clone() for k, v in learner.policy.recurrent.state_dict().items()}
    stats = learner.update(batch)
    assert not stats.dropped and all(np.isfinite(list(stats.losses.values())))
    assert any(not torch.equal(before[k], v) for k, v in learner.policy.recurrent.state_dict().items())
