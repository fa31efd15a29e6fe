"""ScoringReplay (ring buffers, stale pairs, padding) and scoring_step (MSE on sigma and w); the short training run
on the probe's labels of the hand-made scenes is in tests/actors/test_scene_scoring.py."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from learner.config import ConfigError, LossConfig, ModelConfig
from learner.label_batch import LabelBatch
from learner.policy import Policy
from learner.scoring_update import ScoringReplay, predict_scores, scoring_step
from tests.learner.label_batches import HS, X, make_batch


def test_replay_is_a_ring_and_never_draws_stale_pairs() -> None:
    rng = np.random.default_rng(0)
    replay = ScoringReplay(agent_capacity=10, pair_capacity=6, window=4)
    replay.add(make_batch(rng, s=4, p=3, w=4, first_id=0))
    assert len(replay) == 4 and replay.n_pairs == 3
    replay.add(make_batch(rng, s=4, p=2, w=2, first_id=4))  # a short window: padded at the end
    replay.add(make_batch(rng, s=4, p=2, w=4, first_id=8))  # overwrites agents 0, 1
    assert len(replay) == 10 and replay.agents_added == 12
    # pairs of the first batch: (0, 1), (1, 2), (2, 3); those touching agents 0 or 1 are stale
    assert replay.n_pairs == 1 + 2 + 2
    batch = replay.sample(10, 10, rng)
    ids = batch.hidden0[:, 0].astype(int)
    assert set(ids[batch.affect_sample]) == set(range(2, 12))
    np.testing.assert_array_equal(batch.sigma[batch.step_valid], np.repeat(ids[:, None], 4, 1)[batch.step_valid])
    short = (ids >= 4) & (ids < 8)
    np.testing.assert_array_equal(batch.step_valid[short], np.tile([True, True, False, False], (4, 1)))
    assert np.all(batch.step_valid[~short]) and np.all(batch.obs[short][:, 2:] == 0)
    ends = ids[batch.pair]  # [P, 2] the agent ids of each pair
    assert len(ends) == 5 and np.all(ends[:, 0] >= 2)
    np.testing.assert_array_equal(batch.w[:, 0], ends[:, 0])  # each pair's targets travel with its agents
    assert np.all(batch.w_valid[ends[:, 0] >= 4][:, 2:] == (ends[ends[:, 0] >= 4, 0] >= 8)[:, None])
    small = replay.sample(3, 1, rng)
    assert small.affect_sample.sum() == 3 and small.pair.shape == (1, 2)


def test_replay_rejects_what_does_not_fit() -> None:
    rng = np.random.default_rng(1)
    replay = ScoringReplay(agent_capacity=8, pair_capacity=8, window=3)
    with pytest.raises(ConfigError, match="empty"):
        replay.sample(4, 4, rng)
    with pytest.raises(ConfigError, match="window"):
        replay.add(make_batch(rng, s=2, p=1, w=4, first_id=0))
    replay.add(make_batch(rng, s=2, p=1, w=3, first_id=0))
    other = make_batch(rng, s=2, p=1, w=3, first_id=2)
    bad = LabelBatch(**{**other.__dict__, "box_mask": np.zeros((2, 3, X + 1), dtype=bool)})
    with pytest.raises(ConfigError, match="box_mask"):
        replay.add(bad)
    with pytest.raises(ConfigError, match="agent_capacity"):
        ScoringReplay(agent_capacity=0)
    with pytest.raises(ConfigError, match="axis"):
        LabelBatch(**{**other.__dict__, "sigma": np.zeros((3, 3), dtype=np.float32)})


def test_scoring_step_trains_only_the_scoring_nets_towards_the_targets(one_torch_thread: None) -> None:
    rng = np.random.default_rng(2)
    torch.manual_seed(0)
    replay = ScoringReplay(agent_capacity=64, pair_capacity=64, window=4)
    for k in range(4):
        replay.add(make_batch(rng, s=6, p=4, w=4, first_id=6 * k))
    batch = replay.sample(24, 16, rng)
    batch = type(batch)(**{**batch.__dict__, "sigma": (batch.sigma % 2).astype(np.float32),
                           "w": (batch.w % 2).astype(np.float32)})
    policy = Policy(ModelConfig(scoring_hidden=HS))
    encoder_before = [p.detach().clone() for p in policy.obs_encoder.parameters()]
    optimizer = torch.optim.Adam(list(policy.affect.parameters()) + list(policy.related.parameters()), lr=1e-2)
    first = scoring_step(policy, optimizer, batch, LossConfig())
    for _ in range(30):
        last = scoring_step(policy, optimizer, batch, LossConfig())
    assert set(first) == {"scoring_loss", "affect_loss", "related_loss", "sigma_mean", "w_mean"}
    assert last["affect_loss"] < 0.5 * first["affect_loss"] and last["related_loss"] < 0.5 * first["related_loss"]
    assert all(p.grad is None for p in policy.obs_encoder.parameters())
    for before, after in zip(encoder_before, policy.obs_encoder.parameters()):
        assert torch.equal(before, after)
    sigma, w = predict_scores(policy, batch)
    assert sigma.shape == batch.sigma.shape and w.shape == batch.w.shape
    assert 0.0 <= sigma.min() and sigma.max() <= 1.0
