"""The rollout worker's batches (no Ray): time-major and consistent, the curriculum flag, and the learner
tests' world batches (``tests/learner/world_batches.py``) equal to a default worker's."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from actors.rollout import RolloutSettings, RolloutWorker
from env_server.core import BoxPushCore
from env_server.scenarios import build_layout, get_scenario
from learner.batch import STATE_FIELDS, TrajectoryBatch
from learner.config import GroupingConfig, GroupingMode, ModelConfig
from learner.policy import Policy
from learner.weights_io import policy_bytes
from tests.learner.world_batches import WorldRollout

MODEL = ModelConfig(embed_dim=16, num_heads=2, env_cnn_channels=(4, 8), box_cnn_channels=(4, 8), mixer_hidden=8,
                    state_dim=16, scoring_hidden=8)
GROUPING = GroupingConfig(mode=GroupingMode.SINGLE)


def _worker(seed: int = 1, n_envs: int = 3, steps: int = 6) -> RolloutWorker:
    settings = RolloutSettings(n_envs=n_envs, rollout_length=steps, seed=seed, map_seed=0)
    return RolloutWorker(0, get_scenario("close-1b2a-10"), settings, MODEL, GROUPING)


def test_rollout_batch_is_time_major_and_consistent() -> None:
    worker = _worker()
    batch = worker.rollout()
    t, e, n, m = 6, 3, 2, 1
    assert batch.grid.shape == (t + 1, e, n, 9, 11, 11) and batch.actions.shape == (t, e, n)
    assert batch.reward.shape == (t, e) and batch.box_pos.shape == (t + 1, e, m, 2)
    assert batch.env_steps == t * e and batch.agent_steps == t * e * n
    # single mode: one group of both agents per copy, decision positions 0 and 1
    assert (batch.group_id == 0).all() and (np.sort(batch.order, axis=-1) == [0, 1]).all()
    assert np.isfinite(batch.log_prob).all() and (batch.log_prob <= 0).all()
    # the next batch starts where this one ended (the last row is the next batch's first state)
    nxt = worker.rollout()
    assert np.array_equal(nxt.agent_pos[0], batch.agent_pos[-1])
    assert np.array_equal(nxt.grid[0], batch.grid[-1])


def test_rollout_batches_say_whether_the_curriculum_placed_the_starts() -> None:
    from actors.curriculum import ExplorationConfig

    assert _worker().rollout().scenario_starts  # no curriculum unless the settings ask for one
    settings = RolloutSettings(n_envs=3, rollout_length=6, seed=1, map_seed=0, exploration=ExplorationConfig())
    worker = RolloutWorker(0, get_scenario("close-1b2a-10"), settings, MODEL, GROUPING)
    assert not worker.rollout().scenario_starts  # random starts: the curriculum places them


def _assert_same_batch(ours: TrajectoryBatch, theirs: TrajectoryBatch) -> None:
    for field in dataclasses.fields(TrajectoryBatch):
        a, b = getattr(ours, field.name), getattr(theirs, field.name)
        if isinstance(a, np.ndarray):
            assert a.dtype == b.dtype and np.array_equal(a, b), field.name
        elif field.name == "episodes":
            for part in ("returns", "success", "reach_rate", "length"):
                assert np.array_equal(getattr(a, part), getattr(b, part)), part
        elif field.name == "final":
            for part in ("step", "env", *STATE_FIELDS):
                x, y = getattr(a, part), getattr(b, part)
                assert x.dtype == y.dtype and np.array_equal(x, y), f"final.{part}"
        else:
            assert a == b, field.name


@pytest.mark.parametrize(("mode", "memory", "keep"), [(GroupingMode.SINGLE, False, 0.0), (GroupingMode.AUTO, False, 0.0),
                                                      (GroupingMode.DISTANCE, True, 0.0), (GroupingMode.AUTO, True, 0.2)])
def test_the_learner_tests_world_batches_are_a_default_workers(mode: GroupingMode, memory: bool, keep: float) -> None:
    """Episodes of 9 steps end inside batches of 7, other weights arrive in between (with ``model.recurrent``
    and ``model.last_action`` the stored recurrent states too; with ``grouping.keep_margin`` and
    ``grouping.min_group_lifetime`` the previous groups and their ages in the hidden array)."""
    grouping = GroupingConfig(mode=mode, keep_margin=keep, min_group_lifetime=3 if keep else 0)
    scenario = dataclasses.replace(get_scenario("close-1b2a-10"), max_steps=9)
    model = MODEL.replace(recurrent=memory, last_action=memory)
    torch.manual_seed(0)  # the initial weights of each one's policy
    worker = RolloutWorker(0, scenario, RolloutSettings(n_envs=4, rollout_length=7, seed=4, map_seed=0), model,
                           grouping)
    torch.manual_seed(0)
    world = WorldRollout(model, grouping, scenario, n_envs=4, steps=7, seed=4)
    weights = policy_bytes(Policy(model, grouping, seed=3), 5)
    episodes = 0
    for i in range(4):
        if i == 2:
            assert worker.set_weights(weights) == world.set_weights(weights) == 5
        batch = world.next_batch()
        _assert_same_batch(batch, worker.rollout())
        episodes += batch.episodes.count
    assert episodes >= 8  # every copy ended at least two episodes
    assert batch.final.count > 0


def test_a_truncated_episode_keeps_the_state_it_ended_in() -> None:
    """Replaying the batch's actions on a twin of the worker's world: the final states are the twin's
    states after each truncated step, before its reset (and not the next row, a new episode's start)."""
    scenario = dataclasses.replace(get_scenario("close-1b2a-10"), max_steps=4)
    worker = RolloutWorker(0, scenario, RolloutSettings(n_envs=3, rollout_length=9, seed=2, map_seed=0), MODEL,
                           GROUPING)
    twin = BoxPushCore(build_layout(scenario, 0), n_envs=3, mode=scenario.mode, max_steps=4,
                       obs_boxes=MODEL.obs_boxes, seed=2, auto_reset=False)
    batch = worker.rollout()
    final, j = batch.final, 0
    assert final.count == int((batch.truncated & ~batch.terminated).sum()) > 0
    for t in range(batch.steps):
        assert np.array_equal(twin.state().agent_pos, batch.agent_pos[t])
        res = twin.step(batch.actions[t])
        cut = np.flatnonzero(res.truncated & ~res.terminated)
        state, obs = twin.state(), twin.observe()
        for e in cut:
            assert (final.step[j], final.env[j]) == (t, e)
            assert np.array_equal(final.agent_pos[j], state.agent_pos[e])
            assert np.array_equal(final.box_pos[j], state.box_pos[e])
            assert np.array_equal(final.grid[j], obs.grid[e]) and np.array_equal(final.box_mask[j], obs.box_mask[e])
            assert (final.group_id[j] == 0).all() and sorted(final.order[j]) == [0, 1]
            j += 1
        twin.reset(env_ids=np.flatnonzero(res.terminated | res.truncated))
    assert j == final.count
    rows = batch.next_rows()
    cut_rows = np.flatnonzero(batch.truncated.reshape(-1))
    assert (rows[cut_rows] >= (batch.steps + 1) * batch.n_envs).all()


def test_a_far_box_policys_worker_observes_every_live_box() -> None:
    # close-2b4a-30: most agents see no box in their 11x11 window; with far boxes each of the x = 3 slots holds a
    # live box while there is one, so every agent's mask counts the boxes not yet delivered.
    settings = RolloutSettings(n_envs=2, rollout_length=5, seed=3, map_seed=0)
    model = MODEL.model_copy(update={"far_boxes": True})
    worker = RolloutWorker(0, get_scenario("close-2b4a-30"), settings, model, GROUPING)
    assert worker.core.far_boxes
    batch = worker.rollout()
    live = (~batch.delivered).sum(-1)  # [T + 1, E]
    assert (batch.box_mask.sum(-1) == live[..., None]).all()
    window_only = RolloutWorker(0, get_scenario("close-2b4a-30"), settings, MODEL, GROUPING).rollout()
    assert window_only.box_mask.sum() < batch.box_mask.sum()


def test_a_workers_random_copies_group_at_random_in_training_and_the_others_as_learned() -> None:
    settings = RolloutSettings(n_envs=4, rollout_length=6, seed=2, map_seed=0)
    model = MODEL.model_copy(update={"related_prior": 0.05})  # no learned group
    grouping = GroupingConfig(mode=GroupingMode.AUTO, train_random_share=0.5, neighbour_distance=20.0)
    batch = RolloutWorker(0, get_scenario("close-1b2a-10"), settings, model, grouping).rollout()
    grouped = (batch.group_id[..., 0] == batch.group_id[..., 1])  # [T + 1, E]: the two agents in one group
    assert not grouped[:, 2:].any() and grouped[:, :2].any()
