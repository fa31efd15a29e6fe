"""What the group encoder's tokens add to the codes: ``model.recurrent`` (a GRU over each agent's codes, its state
carried in the policy's hidden array by the caller and stored per row in the batch, from which the learner's passes
recompute what the actor did), ``model.last_action`` (an embedding of each agent's previous action, whose one-hot
rides in the same array), ``model.frame_stack`` (the previous codes, stacked in the same array) and
``model.agent_ids`` (an embedding of each agent's index)."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest
import torch

from env_server.scenarios import get_scenario
from learner.config import ConfigError, GroupingConfig, GroupingMode, LossConfig, ModelConfig
from env_server.constants import NUM_ACTIONS
from learner.batch import TrajectoryBatch
from learner.networks.actor import action_log_prob
from learner.policy import Policy
from learner.rows import StateRows
from learner.train_config import LearnerConfig
from learner.update import Learner
from tests.learner.world_batches import WorldRollout, recomputed_log_probs

MODEL = ModelConfig(embed_dim=16, num_heads=2, env_cnn_channels=(4, 8), box_cnn_channels=(4, 8), mixer_hidden=8,
                    state_dim=16, scoring_hidden=8, recurrent=True)
GROUPING = GroupingConfig(mode=GroupingMode.DISTANCE)


def _observations(n_envs: int, n_agents: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    grid = (rng.random((n_envs, n_agents, 9, 11, 11)) < 0.15).astype(np.uint8)
    return grid, rng.random((n_envs, n_agents, 3)) < 0.6, rng.integers(0, 6, size=(n_envs, n_agents, 2))


NONE = GroupingConfig(mode=GroupingMode.NONE)
"""The baselines' grouping: every agent its own group."""


def _second_batch(model: ModelConfig, grouping: GroupingConfig, weights: bytes) -> TrajectoryBatch:
    """The second batch of a short-episode ``close-2b4a-14`` world with these weights (it starts inside episodes,
    so its first rows carry a recurrent state)."""
    scenario = dataclasses.replace(get_scenario("close-2b4a-14"), max_steps=5)
    world = WorldRollout(model, grouping, scenario, n_envs=4, steps=7, seed=2)
    world.set_weights(weights)
    world.next_batch()
    return world.next_batch()


def _assert_the_update_moves_the_token_weights(learner: Any, batch: TrajectoryBatch) -> None:
    """One update of ``learner`` (SOS-MARL's, MAPPO's or QMIX's) on ``batch`` is finite and moves every weight of
    its policy's :meth:`Policy.tokens`."""
    before = [p.detach().clone() for p in learner.policy.token_parameters()]
    stats = learner.update(batch)
    assert all(np.isfinite(v) for v in stats.losses.values())
    after = learner.policy.token_parameters()
    assert all(not torch.equal(a, b) for a, b in zip(before, after, strict=True))


def test_the_option_adds_a_gru_and_draws_every_other_weight_as_before() -> None:
    plain, recurrent = Policy(MODEL.replace(recurrent=False), GROUPING, seed=4), Policy(MODEL, GROUPING, seed=4)
    theirs = recurrent.state_dict()
    assert {k for k in theirs if k not in plain.state_dict()} == {
        *(f"recurrent.gru.{name}" for name in ("weight_ih", "weight_hh", "bias_ih", "bias_hh")), "recurrent.gate"}
    for key, value in plain.state_dict().items():
        assert torch.equal(theirs[key], value), key
    assert plain.hidden_size == plain.affect.hidden_size and plain.recurrent_size == 0
    assert recurrent.hidden_size == recurrent.affect.hidden_size + MODEL.embed_dim
    both = Policy(MODEL.replace(last_action=True), GROUPING, seed=4).state_dict()
    assert {k for k in both if k not in theirs} == {"last_action.embed.weight"}
    assert all(torch.equal(both[key], value) for key, value in theirs.items())


def test_frame_stacking_adds_a_gated_projection_of_the_previous_codes_and_no_other_weight() -> None:
    plain = Policy(MODEL.replace(recurrent=False), GROUPING, seed=4)
    stacked = Policy(MODEL.replace(recurrent=False, frame_stack=3), GROUPING, seed=4)
    theirs = stacked.state_dict()
    assert {k for k in theirs if k not in plain.state_dict()} == {"recurrent.proj.weight", "recurrent.proj.bias",
                                                                     "recurrent.gate"}
    assert all(torch.equal(theirs[key], value) for key, value in plain.state_dict().items())
    assert stacked.memory_size == 2 * MODEL.embed_dim
    with pytest.raises(ConfigError, match="two memories"):
        MODEL.replace(frame_stack=2)  # MODEL has the GRU memory


def test_the_stacked_codes_shift_along_the_steps_and_change_the_decision() -> None:
    policy = _opened(Policy(MODEL.replace(recurrent=False, frame_stack=3), GROUPING, seed=1))
    d = MODEL.embed_dim
    grid, box_mask, agent_pos = _observations(3, 4)
    first = policy.act(grid, box_mask, agent_pos, greedy=True)
    state = policy.split_hidden(first.hidden)[1]  # [E, N, 2d]: f_t, then f_{t-1} (none yet)
    assert np.abs(state[..., :d]).max() > 0 and not state[..., d:].any()
    other_grid = _observations(3, 4, seed=5)[0]
    second = policy.act(other_grid, box_mask, agent_pos, first.hidden, greedy=True)
    later = policy.split_hidden(second.hidden)[1]
    np.testing.assert_allclose(later[..., d:], state[..., :d], rtol=1e-6)  # the previous step's code moved back
    assert not np.allclose(later[..., :d], state[..., :d])
    again = policy.act(grid, box_mask, agent_pos, first.hidden, greedy=True)  # the first step again, with a past
    assert not np.allclose(again.values, first.values)


def test_an_untrained_memory_or_id_embedding_leaves_the_decisions_as_they_were() -> None:
    grid, box_mask, agent_pos = _observations(3, 4)
    plain = Policy(MODEL.replace(recurrent=False), GROUPING, seed=1)
    plain_first = plain.act(grid, box_mask, agent_pos, greedy=True)
    plain_again = plain.act(grid, box_mask, agent_pos, plain_first.hidden, greedy=True)  # sigma moved on: the order
    for model in (MODEL, MODEL.replace(recurrent=False, agent_ids=4), MODEL.replace(agent_ids=4),
                  MODEL.replace(recurrent=False, last_action=True), MODEL.replace(last_action=True, agent_ids=4),
                  MODEL.replace(recurrent=False, frame_stack=3)):
        policy = Policy(model, GROUPING, seed=1)
        first = policy.act(grid, box_mask, agent_pos, greedy=True)
        again = policy.act(grid, box_mask, agent_pos, first.hidden, greedy=True)
        # The gate and the embedding start at zero: the memoryless, id-free policy's decisions.
        for out, expected in ((first, plain_first), (again, plain_again)):
            assert np.array_equal(out.actions, expected.actions)
            np.testing.assert_allclose(out.values, expected.values, rtol=1e-5, atol=1e-6)


def _opened(policy: Policy) -> Policy:
    """The policy with its memory's gate and its id embedding moved off zero (as training moves them)."""
    with torch.no_grad():
        if policy.recurrent is not None:
            policy.recurrent.gate.fill_(1.0)
        if policy.agent_embed is not None:
            policy.agent_embed.weight.normal_(generator=torch.Generator().manual_seed(0))
        if policy.last_action is not None:
            policy.last_action.embed.weight.normal_(generator=torch.Generator().manual_seed(1))
    return policy


def test_the_recurrent_state_rides_in_the_hidden_array_and_changes_the_decision() -> None:
    policy = _opened(Policy(MODEL, GROUPING, seed=1))
    grid, box_mask, agent_pos = _observations(3, 4)
    first = policy.act(grid, box_mask, agent_pos, greedy=True)  # greedy: the values read the decided actions
    assert first.hidden.shape == (3, 4, policy.hidden_size)
    affect, state = policy.split_hidden(first.hidden)
    assert np.abs(state).max() > 0 and affect.shape[-1] == policy.affect.hidden_size
    # The same observations again: with the carried state the values differ, from a fresh one they do not.
    again = policy.act(grid, box_mask, agent_pos, first.hidden, greedy=True)
    fresh = policy.act(grid, box_mask, agent_pos, greedy=True)
    assert not np.allclose(again.values, first.values)
    np.testing.assert_allclose(fresh.values, first.values, rtol=1e-5, atol=1e-6)
    # The affect GRU's part evolves as it does without the option (the scorers read the codes themselves).
    plain = Policy(MODEL.replace(recurrent=False), GROUPING, seed=1)
    plain_first = plain.act(grid, box_mask, agent_pos, greedy=True)
    np.testing.assert_allclose(affect, plain_first.hidden, rtol=1e-5, atol=1e-6)


def test_the_previous_action_rides_in_the_hidden_array_and_changes_the_decision() -> None:
    model = MODEL.replace(recurrent=False, last_action=True)
    policy = _opened(Policy(model, GROUPING, seed=1))
    assert policy.recurrent_size == NUM_ACTIONS and policy.hidden_size == policy.affect.hidden_size + NUM_ACTIONS
    grid, box_mask, agent_pos = _observations(3, 4)
    first = policy.act(grid, box_mask, agent_pos, greedy=True)
    affect, previous = policy.split_hidden(first.hidden)
    assert np.array_equal(previous, np.eye(NUM_ACTIONS, dtype=np.float32)[first.actions])  # the decided actions
    # The same observations after other previous actions: other values; after none (a fresh episode): the same.
    shifted = first.hidden.copy()
    policy.split_hidden(shifted)[1][:] = np.eye(NUM_ACTIONS, dtype=np.float32)[(first.actions + 1) % NUM_ACTIONS]
    assert not np.allclose(policy.act(grid, box_mask, agent_pos, shifted, greedy=True).values, first.values)
    fresh = policy.act(grid, box_mask, agent_pos, np.zeros_like(first.hidden), greedy=True)
    np.testing.assert_allclose(fresh.values, first.values, rtol=1e-5, atol=1e-6)
    # With the memory too, the one-hot comes after the GRU's state, which it leaves as it was.
    both = _opened(Policy(MODEL.replace(last_action=True), GROUPING, seed=1))
    memory = _opened(Policy(MODEL, GROUPING, seed=1))
    out = both.act(grid, box_mask, agent_pos, greedy=True)
    np.testing.assert_allclose(out.hidden[..., :-NUM_ACTIONS], memory.act(grid, box_mask, agent_pos, greedy=True).hidden,
                               rtol=1e-5, atol=1e-6)
    assert np.array_equal(out.hidden[..., -NUM_ACTIONS:], np.eye(NUM_ACTIONS, dtype=np.float32)[out.actions])
    with pytest.raises(ValueError, match="model.last_action needs the previous action's one-hot of width 5"):
        both.tokens(torch.zeros(2, MODEL.embed_dim), torch.zeros(2, MODEL.embed_dim))


@pytest.mark.parametrize(("agent_ids", "last_action", "stack"), [(0, False, 1), (4, False, 1), (0, True, 1),
                                                                 (0, False, 3)])
def test_the_learner_recomputes_the_behaviour_log_probs_from_the_stored_state(agent_ids: int, last_action: bool,
                                                                             stack: int) -> None:
    model = MODEL.replace(agent_ids=agent_ids, last_action=last_action, recurrent=stack == 1, frame_stack=stack)
    policy = Policy(model, GROUPING, seed=0)
    learner = Learner(_opened(Policy(model, GROUPING, seed=0)), LearnerConfig(epochs=1, minibatches=1), LossConfig(),
                      seed=3)
    policy.load_state_dict(learner.policy.state_dict())
    batch = _second_batch(model, GROUPING, learner.weights())
    n_envs, n_agents, width = batch.n_envs, batch.n_agents, policy.recurrent_size
    assert width == MODEL.embed_dim * max(1, stack - 1) + (NUM_ACTIONS if last_action else 0)
    assert batch.recurrent.shape == (batch.steps + 1, n_envs, n_agents, width)
    assert batch.final.count > 0 and batch.final.recurrent.shape == (batch.final.count, n_agents, width)
    assert np.abs(batch.final.recurrent).max() > 0
    # A row right after an episode's end starts from the zero state, a row inside an episode does not.
    ended = batch.terminated | batch.truncated  # [T, E]
    after = np.argwhere(ended)
    assert after.size and all(not batch.recurrent[t + 1, e].any() for t, e in after)
    inside = np.argwhere(~ended)
    assert all(batch.recurrent[t + 1, e].any() for t, e in inside)
    if last_action:  # inside an episode, each row holds the actions of the row before
        one_hot = np.eye(NUM_ACTIONS, dtype=np.float32)
        assert all(np.array_equal(batch.recurrent[t + 1, e, :, -NUM_ACTIONS:], one_hot[batch.actions[t, e]])
                   for t, e in inside)
    data = StateRows.of(batch, policy.device, prepare=policy.prepare)
    recomputed, behaviour = recomputed_log_probs(policy, data, batch)
    assert torch.allclose(recomputed, behaviour, atol=1e-4)
    # Without the stored state (a fresh episode's zeros everywhere) the pass would not match.
    stateless = dataclasses.replace(data, obs=dataclasses.replace(data.obs, recurrent=torch.zeros_like(data.obs.recurrent)))
    assert not torch.allclose(recomputed_log_probs(policy, stateless, batch)[0], behaviour, atol=1e-4)
    _assert_the_update_moves_the_token_weights(learner, batch)



@pytest.mark.parametrize("agent_ids", [0, 4])
def test_mappos_recurrent_actor_learns_from_the_stored_state(agent_ids: int) -> None:
    from learner.agent_nets import actor_logits
    from learner.baseline_config import MappoConfig
    from learner.mappo import MappoLearner

    model = MODEL.replace(agent_ids=agent_ids)
    learner = MappoLearner(_opened(Policy(model, NONE, seed=0)), MappoConfig(ppo_epochs=1), seed=1)
    batch = _second_batch(model, NONE, learner.weights())
    data = StateRows.of(batch)
    rows = torch.arange(batch.steps * batch.n_envs)
    with torch.no_grad():
        logits = actor_logits(learner.policy, data.grid[rows].flatten(0, 1), data.box_mask[rows].flatten(0, 1),
                              data.recurrent[rows].flatten(0, 1), torch.arange(batch.n_agents).repeat(len(rows)))
    recomputed = action_log_prob(logits, torch.from_numpy(batch.actions.reshape(-1)))
    assert torch.allclose(recomputed, torch.from_numpy(batch.log_prob.reshape(-1)), atol=1e-4)
    _assert_the_update_moves_the_token_weights(learner, batch)


@pytest.mark.parametrize(("agent_ids", "last_action"), [(0, False), (4, False), (0, True)])
def test_qmixs_recurrent_agent_acts_and_learns_from_the_stored_state(agent_ids: int, last_action: bool) -> None:
    from learner.agent_nets import agent_q
    from learner.baseline_config import QmixConfig
    from learner.qmix import QmixLearner

    model = MODEL.replace(agent_ids=agent_ids, last_action=last_action)
    learner = QmixLearner(_opened(Policy(model, NONE, seed=0)), QmixConfig(warmup_transitions=1, batch_rows=16),
                          seed=1)
    batch = _second_batch(model, NONE, learner.weights())
    assert np.abs(batch.recurrent).max() > 0  # the epsilon-greedy acting carried the memory
    data = StateRows.of(batch)
    rows = torch.arange(batch.steps * batch.n_envs)
    index = torch.arange(batch.n_agents).repeat(len(rows))
    with torch.no_grad():
        q = agent_q(learner.policy, data.grid[rows].flatten(0, 1), data.box_mask[rows].flatten(0, 1),
                    data.recurrent[rows].flatten(0, 1), index)[0]
        blind = agent_q(learner.policy, data.grid[rows].flatten(0, 1), data.box_mask[rows].flatten(0, 1),
                        torch.zeros_like(data.recurrent[rows].flatten(0, 1)), index)[0]
    assert not torch.allclose(q, blind)
    # The GRU's four, its gate, the embeddings.
    assert len(learner.policy.token_parameters()) == 5 + (agent_ids > 0) + last_action
    if last_action:  # epsilon-greedy acting wrote the actions it took
        inside = np.argwhere(~(batch.terminated | batch.truncated))
        assert all(np.array_equal(batch.recurrent[t + 1, e, :, -NUM_ACTIONS:],
                                  np.eye(NUM_ACTIONS, dtype=np.float32)[batch.actions[t, e]]) for t, e in inside)
    _assert_the_update_moves_the_token_weights(learner, batch)


def test_agent_ids_tell_the_agents_apart_and_bound_the_team() -> None:
    model = MODEL.replace(recurrent=False)
    grid, box_mask, agent_pos = _observations(2, 4, seed=5)
    swap = [1, 0, 2, 3]
    for ids, tells_apart in ((0, False), (4, True)):
        policy = _opened(Policy(model.replace(agent_ids=ids), NONE, seed=2))  # alone: its inputs are its own
        first = policy.act(grid, box_mask, agent_pos, greedy=True).values
        swapped = policy.act(grid[:, swap], box_mask[:, swap], agent_pos[:, swap], greedy=True).values
        assert np.allclose(swapped[:, swap], first, atol=1e-6) is not tells_apart
    policy = Policy(model.replace(agent_ids=3), NONE, seed=2)
    with pytest.raises(ConfigError, match="knows 3 agent indices"):
        policy.act(grid, box_mask, agent_pos)
    flat_grid = torch.from_numpy(grid.reshape(-1, *grid.shape[2:]))
    with pytest.raises(ValueError, match="needs each agent's index"):
        policy.prepare(flat_grid, torch.from_numpy(box_mask.reshape(-1, 3)))
