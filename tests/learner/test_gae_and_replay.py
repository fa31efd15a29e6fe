"""GAE against a slow reference, the actor's advantage forms, the anchor and value losses, the critic replay."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from learner.advantages import gae
from learner.batch import STATE_FIELDS, EpisodeStats, FinalStates, TrajectoryBatch
from learner.config import AdvantageForm, ConfigError, LossConfig
from learner.critic_replay import CriticReplay
from learner.losses import anchor_loss, value_loss
from learner.train_config import LearnerConfig
from learner.update import _actor_advantage
from learner.advantages import match_leader_scale


def _gae_reference(rewards, values, terminated, truncated, gamma, lam, final_values=None):
    """One copy and one agent at a time, straight from the definition."""
    steps, n_envs = terminated.shape
    out = np.zeros(rewards.shape, np.float64)
    for idx in np.ndindex(*rewards.shape[1:]):
        e = idx[0]
        running = 0.0
        for t in reversed(range(steps)):
            if terminated[t, e]:
                nxt, running = 0.0, 0.0
            elif truncated[t, e]:
                nxt, running = (values if final_values is None else final_values)[(t, *idx)], 0.0
            else:
                nxt = values[(t + 1, *idx)]
            delta = rewards[(t, *idx)] + gamma * nxt - values[(t, *idx)]
            running = delta + gamma * lam * running
            out[(t, *idx)] = running
    return out


@pytest.mark.parametrize("shape", [(7, 3), (9, 4, 2)])
def test_gae_matches_the_reference(shape: tuple[int, ...]) -> None:
    rng = np.random.default_rng(0)
    steps, n_envs = shape[:2]
    rewards = rng.normal(size=shape).astype(np.float32)
    values = rng.normal(size=(steps + 1, *shape[1:])).astype(np.float32)
    terminated = rng.random((steps, n_envs)) < 0.15
    truncated = (rng.random((steps, n_envs)) < 0.3) & ~terminated
    got = gae(torch.from_numpy(rewards), torch.from_numpy(values), torch.from_numpy(terminated),
              torch.from_numpy(truncated), 0.9, 0.8)
    assert np.allclose(got.numpy(), _gae_reference(rewards, values, terminated, truncated, 0.9, 0.8), atol=1e-5)
    # a truncated transition bootstraps from the value of the state its episode ended in
    final = rng.normal(size=(steps, *shape[1:])).astype(np.float32)
    got = gae(torch.from_numpy(rewards), torch.from_numpy(values), torch.from_numpy(terminated),
              torch.from_numpy(truncated), 0.9, 0.8, torch.from_numpy(final))
    expected = _gae_reference(rewards, values, terminated, truncated, 0.9, 0.8, final)
    assert np.allclose(got.numpy(), expected, atol=1e-5) and truncated.any()


def test_gae_by_hand() -> None:
    # r = (1, 0), V = (0.5, 0.25, 2), gamma = 0.5, lambda = 1: delta = (1 + 0.125 - 0.5, 0 + 1 - 0.25)
    got = gae(torch.tensor([[1.0], [0.0]]), torch.tensor([[0.5], [0.25], [2.0]]), torch.zeros(2, 1, dtype=torch.bool),
              torch.zeros(2, 1, dtype=torch.bool), 0.5, 1.0)
    assert torch.allclose(got[:, 0], torch.tensor([0.625 + 0.5 * 0.75, 0.75]))


def test_next_rows_point_truncations_at_their_final_states() -> None:
    batch = _batch(3, 2, [])
    # transitions (t=1, e=0) and (t=2, e=1) truncated: final rows (T + 1) * E + 0 and + 1
    two = {name: getattr(batch, name)[0] for name in STATE_FIELDS}  # any two states ([E = 2, ...] of row 0)
    cut = dataclasses.replace(batch, final=FinalStates(step=np.array([1, 2]), env=np.array([0, 1]), **two))
    assert batch.next_rows().tolist() == [2, 3, 4, 5, 6, 7]
    assert cut.next_rows().tolist() == [2, 3, 8, 5, 6, 9]


def test_sequential_advantage_takes_gae_for_the_last_decider_only() -> None:
    critic = torch.full((2, 3), -1.0)
    returns = torch.full((2, 3), 5.0)
    mask = torch.tensor([[True, True, True], [True, False, False]])
    out = _actor_advantage(LossConfig(advantage=AdvantageForm.SEQUENTIAL), critic, returns, mask)
    assert out.tolist() == [[-1.0, -1.0, 5.0], [5.0, -1.0, -1.0]]  # a lone agent is its group's last decider
    assert torch.equal(_actor_advantage(LossConfig(advantage=AdvantageForm.CRITIC), critic, returns, mask), critic)
    assert torch.equal(_actor_advantage(LossConfig(advantage=AdvantageForm.GAE), critic, returns, mask), returns)
    mixed = _actor_advantage(LossConfig(advantage=AdvantageForm.MIX, advantage_mix=0.25), critic, returns, mask)
    assert torch.allclose(mixed, torch.full((2, 3), 0.25 * 5 - 0.75))


def test_anchor_loss_sums_the_groups_of_each_state() -> None:
    q_group = torch.tensor([1.0, 2.0, 4.0])
    group_env = torch.tensor([0, 0, 1])
    assert float(anchor_loss(q_group, group_env, torch.tensor([3.0, 5.0]))) == pytest.approx((0 + 1) / 2)


def test_value_loss_ignores_padding() -> None:
    values = torch.tensor([[1.0, 9.0]])
    assert float(value_loss(values, torch.tensor([[3.0, 0.0]]), torch.tensor([[True, False]]))) == 4.0


def _batch(steps: int, n_envs: int, rewarded: list[tuple[int, int]]) -> TrajectoryBatch:
    n, m = 2, 1
    reward = np.zeros((steps, n_envs), np.float32)
    for t, e in rewarded:
        reward[t, e] = 1.0
    z = np.zeros
    rows = dict(
        grid=z((steps + 1, n_envs, n, 9, 11, 11), np.uint8), box_mask=z((steps + 1, n_envs, n, 3), bool),
        agent_pos=z((steps + 1, n_envs, n, 2), np.int16), last_action=z((steps + 1, n_envs, n), np.int8),
        box_pos=z((steps + 1, n_envs, m, 2), np.int16), delivered=z((steps + 1, n_envs, m), bool),
        potential=z((steps + 1, n_envs, m), np.int32), group_id=z((steps + 1, n_envs, n), np.int64),
        order=z((steps + 1, n_envs, n), np.int64), recurrent=z((steps + 1, n_envs, n, 0), np.float32),
    )
    return TrajectoryBatch(
        **rows, actions=z((steps, n_envs, n), np.int64),
        log_prob=z((steps, n_envs, n), np.float32), reward=reward, terminated=z((steps, n_envs), bool),
        truncated=z((steps, n_envs), bool), policy_version=0, worker_id=0, height=10, width=10,
        episodes=EpisodeStats.empty(), final=FinalStates.concat([], {name: a[0] for name, a in rows.items()}),
    )


def test_replay_is_bounded_and_oversamples_rewarded_rows() -> None:
    replay = CriticReplay(3, seed=0)
    for i in range(5):
        replay.add(_batch(8, 4, [(2, 1)] if i == 4 else []))
    assert len(replay) == 3  # the two oldest batches went
    assert replay.rewarded_rows == 1
    hits = 0
    for _ in range(60):
        sample = replay.sample(6, 0.5)
        assert len(sample.rows) <= 6 and np.all(np.diff(sample.rows) > 0)
        assert sample.rows.min() >= 0 and sample.rows.max() < 8 * 4
        hits += int(sample.batch.reward.reshape(-1)[sample.rows].max() > 0)
    # the rewarded batch is drawn a third of the time, and then its one rewarded row always comes
    assert 10 <= hits <= 35
    with pytest.raises(ValueError):
        CriticReplay(0)


def test_replay_draws_its_stated_shares_of_rewarded_and_penalised_rows() -> None:
    replay = CriticReplay(1, seed=1)
    batch = _batch(16, 8, [(1, 1), (5, 2)])  # 128 rows: 2 rewarded, 3 penalised (lone pushes), the rest 0
    reward = batch.reward.copy()
    reward[[3, 7, 9], [0, 4, 6]] = -0.5 + np.array([0.2, -0.2, 0.0], np.float32)  # with shaping
    reward[0, 0], reward[0, 1] = 0.2, -0.2  # shaping alone: neither
    batch = dataclasses.replace(batch, reward=reward)
    replay.add(batch)
    assert replay.rewarded_rows == 2 and replay.penalised_rows == 3
    flat = reward.reshape(-1)
    counts = np.zeros(3)
    for _ in range(400):
        rows = replay.sample(20, 0.25, 0.25).rows
        counts += [(flat[rows] > 0.5).sum(), (flat[rows] < -0.25).sum(), len(rows)]
    # 5 rewarded and 5 penalised draws a minibatch, with replacement: 2 (1 - 1/2^5) = 1.94 and 3 (1 - (2/3)^5)
    # = 2.60 distinct rows expected (uniform sampling alone: 0.31 and 0.47 of 20 rows)
    assert 1.85 <= counts[0] / 400 <= 2.0 and 2.5 <= counts[1] / 400 <= 3.0
    with pytest.raises(ConfigError, match="replay_penalised_fraction"):
        LearnerConfig(replay_rewarded_fraction=0.8, replay_penalised_fraction=0.3)


def test_replay_settings_are_validated() -> None:
    with pytest.raises(ConfigError, match="replay_batches"):
        LearnerConfig(replay_steps=2, replay_batches=0)
    with pytest.raises(ConfigError, match="replay_rewarded_fraction"):
        LearnerConfig(replay_rewarded_fraction=1.5)


def _match_by_loops(critic: torch.Tensor, gae_adv: torch.Tensor, leaders: torch.Tensor, last: torch.Tensor) -> list:
    """The reference: the factor from plain lists (sample standard deviations), applied cell by cell."""
    def std(xs: list[float]) -> float:
        mean = sum(xs) / len(xs)
        return (sum((x - mean) ** 2 for x in xs) / (len(xs) - 1)) ** 0.5
    lead_values = [float(critic[g, k]) for g in range(critic.shape[0]) for k in range(critic.shape[1]) if leaders[g, k]]
    last_values = [float(gae_adv[g, k]) for g in range(critic.shape[0]) for k in range(critic.shape[1]) if last[g, k]]
    factor = min(std(last_values) / std(lead_values), 100.0)
    return [[float(critic[g, k]) * factor if leaders[g, k] else float(critic[g, k]) for k in range(critic.shape[1])]
            for g in range(critic.shape[0])]


def test_the_leaders_critic_advantages_take_the_spread_of_the_last_deciders_gae() -> None:
    gen = torch.Generator().manual_seed(0)
    critic = 0.05 * torch.randn(6, 3, generator=gen)
    gae_adv = 1.5 * torch.randn(6, 3, generator=gen)
    mask = torch.tensor([[1, 1, 1], [1, 1, 0], [1, 0, 0], [1, 1, 0], [1, 1, 1], [1, 1, 0]], dtype=torch.bool)
    last = torch.zeros_like(mask)
    last.scatter_(1, mask.long().sum(1, keepdim=True) - 1, True)
    leaders = mask & ~last
    out = match_leader_scale(critic, gae_adv, leaders, last)
    assert torch.allclose(out, torch.tensor(_match_by_loops(critic, gae_adv, leaders, last)))
    assert torch.allclose(out[leaders].std(), gae_adv[last].std())
    assert torch.equal(out[~leaders], critic[~leaders])  # the last deciders (and padding) untouched
    # Through the actor's advantage: the last deciders take GAE, the leaders the rescaled critic.
    cfg = LossConfig(advantage=AdvantageForm.SEQUENTIAL, match_leader_scale=True)
    chosen = _actor_advantage(cfg, critic, gae_adv, mask)
    assert torch.allclose(chosen[leaders], out[leaders]) and torch.equal(chosen[last], gae_adv[last])
    # Too few leaders, or none that differ: nothing to match.
    one = torch.zeros_like(mask)
    one[0, 0] = True
    assert torch.equal(match_leader_scale(critic, gae_adv, one, last), critic)
    flat = torch.full_like(critic, 0.3)
    assert torch.equal(match_leader_scale(flat, gae_adv, leaders, last), flat)


def test_leader_gae_weight_blends_the_leaders_advantage_only() -> None:
    gen = torch.Generator().manual_seed(4)
    critic, gae_adv = torch.randn(5, 3, generator=gen), torch.randn(5, 3, generator=gen)
    mask = torch.tensor([[1, 1, 1], [1, 1, 0], [1, 0, 0], [1, 1, 0], [1, 1, 1]], dtype=torch.bool)
    chosen = _actor_advantage(LossConfig(advantage=AdvantageForm.SEQUENTIAL, leader_gae_weight=0.25), critic, gae_adv,
                              mask)
    for g in range(5):
        k = int(mask[g].sum())
        for m in range(k):  # leaders m < k - 1 blend; the last decider (and a lone agent) takes GAE
            want = gae_adv[g, m] if m == k - 1 else 0.25 * gae_adv[g, m] + 0.75 * critic[g, m]
            assert torch.isclose(chosen[g, m], want)
    plain = _actor_advantage(LossConfig(advantage=AdvantageForm.SEQUENTIAL), critic, gae_adv, mask)
    last = torch.zeros_like(mask)
    last.scatter_(1, mask.long().sum(1, keepdim=True) - 1, True)
    assert torch.equal(plain[mask & ~last], critic[mask & ~last])
    scheduled = _actor_advantage(LossConfig(advantage=AdvantageForm.SEQUENTIAL, leader_gae_weight=0.25), critic,
                                 gae_adv, mask, leader_weight=1.0)
    assert torch.equal(scheduled[mask], gae_adv[mask])  # beta 1: every position takes GAE


def test_leader_weight_follows_its_schedule_on_the_entropy_clock() -> None:
    constant = LossConfig(leader_gae_weight=0.5)
    assert [constant.leader_weight(u) for u in (0, 100, 10_000)] == [0.5, 0.5, 0.5]
    ramp = LossConfig(leader_gae_weight=0.5, leader_gae_weight_final=1.0, leader_gae_weight_updates=200)
    assert [ramp.leader_weight(u) for u in (0, 100, 200, 5_000)] == pytest.approx([0.5, 0.75, 1.0, 1.0])
    assert LossConfig(leader_gae_weight_final=1.0, leader_gae_weight_updates=0).leader_weight(0) == 1.0
    later = LossConfig(leader_gae_weight=0.5, leader_gae_weight_final=1.0, leader_gae_weight_after=400,
                       leader_gae_weight_updates=200)
    assert [later.leader_weight(u) for u in (0, 400, 500, 600, 900)] == pytest.approx([0.5, 0.5, 0.75, 1.0, 1.0])
    with pytest.raises(ConfigError, match="leader_gae_weight_final"):
        LossConfig(leader_gae_weight_final=1.5)


def test_the_entropy_weight_decays_while_the_curriculum_runs_and_goes_on_from_there() -> None:
    loss = LossConfig(entropy_coef=0.03, entropy_coef_final=0.002, entropy_decay_updates=100,
                      entropy_coef_curriculum=0.01, entropy_curriculum_updates=200)
    # the clock at 0 (the curriculum runs): the learner's own update count drives the decay to 0.01
    assert [loss.entropy_weight(0, u) for u in (0, 100, 200, 900)] == pytest.approx([0.03, 0.02, 0.01, 0.01])
    # the curriculum ended at learner update 100 (weight 0.02): the schedule after it starts there
    assert [loss.entropy_weight(u, 100 + u) for u in (0, 50, 100, 400)] == pytest.approx([0.02, 0.011, 0.002, 0.002])
    plain = loss.replace(entropy_coef_curriculum=None)
    assert [plain.entropy_weight(0, u) for u in (0, 900)] == pytest.approx([0.03, 0.03])
    assert plain.entropy_weight(50, 950) == pytest.approx(plain.entropy_weight(50)) == pytest.approx(0.016)
    eager = loss.replace(entropy_decay_after_curriculum=False)  # one clock from the first update: no curriculum phase
    assert eager.entropy_weight(50, 50) == pytest.approx(0.016)
