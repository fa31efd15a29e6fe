"""The baselines' pure pieces against loop references, the replay's bounds, and one update of each learner."""

from __future__ import annotations

import dataclasses
import io

import numpy as np
import pytest
import torch

from learner.baseline_config import BaselineConfig, MappoConfig, QmixConfig
from learner.baselines import make_learner
from learner.config import ConfigError, GroupingConfig, GroupingMode, LossConfig, ModelConfig
from learner.episode_replay import EpisodeReplay
from learner.mappo import MappoLearner, ValueNorm, clipped_value_loss, huber
from learner.policy import Policy
from learner.q_acting import epsilon_greedy
from learner.qmix import QmixLearner, epsilon_schedule, gradient_steps_earned, next_agent_values, q_targets
from learner.train_config import LearnerConfig
from learner.weights_io import policy_from_bytes
from tests.learner.world_batches import WorldRollout

MODEL = ModelConfig(embed_dim=16, num_heads=2, env_cnn_channels=(4, 8), box_cnn_channels=(4, 8), mixer_hidden=8,
                    state_dim=16, scoring_hidden=8)
NONE = GroupingConfig(mode=GroupingMode.NONE)


def _world(seed: int = 1, n_envs: int = 3, steps: int = 6) -> WorldRollout:
    return WorldRollout(MODEL, NONE, n_envs=n_envs, steps=steps, seed=seed)


# ---------------------------------------------------------------- pure pieces vs loops


def test_huber_and_clipped_value_loss_match_a_loop() -> None:
    gen = torch.Generator().manual_seed(0)
    v, old, g = (torch.randn(40, generator=gen) * 8 for _ in range(3))
    expected = []
    for i in range(40):
        def h(e: float) -> float:
            return 0.5 * e * e if abs(e) <= 10.0 else 10.0 * (abs(e) - 5.0)
        clipped = float(old[i]) + min(max(float(v[i] - old[i]), -0.2), 0.2)
        expected.append(max(h(float(g[i] - v[i])), h(float(g[i]) - clipped)))
    got = clipped_value_loss(v, old, g, clip_eps=0.2, huber_delta=10.0)
    assert got.item() == pytest.approx(float(np.mean(expected)), rel=1e-5)
    assert clipped_value_loss(v, old, g, 0.2, 10.0, clipped=False).item() == pytest.approx(
        float(huber(g - v, 10.0).mean()), rel=1e-6)


def test_value_norm_matches_a_loop_and_round_trips() -> None:
    norm = ValueNorm(beta=0.9)
    mean = mean_sq = debias = 0.0
    gen = torch.Generator().manual_seed(1)
    for _ in range(5):
        x = torch.randn(7, 3, generator=gen) * 4 + 2
        norm.update(x)
        mean = 0.9 * mean + 0.1 * float(x.double().mean())
        mean_sq = 0.9 * mean_sq + 0.1 * float((x.double() ** 2).mean())
        debias = 0.9 * debias + 0.1
    m, var = mean / debias, max(mean_sq / debias - (mean / debias) ** 2, 1e-2)
    got_m, got_var = norm.stats()
    assert float(got_m) == pytest.approx(m) and float(got_var) == pytest.approx(var)
    x = torch.tensor([1.0, -3.0, 10.0])
    assert torch.allclose(norm.denormalise(norm.normalise(x)), x, atol=1e-5)
    assert torch.allclose(norm.normalise(x), (x - m) / var**0.5, atol=1e-5)


def test_epsilon_schedule() -> None:
    for step in (0, 1, 12_500, 49_999, 50_000, 10**7):
        expected = 1.0 + min(1.0, step / 50_000) * (0.05 - 1.0)
        assert epsilon_schedule(step, 1.0, 0.05, 50_000) == pytest.approx(expected)
    assert epsilon_schedule(5, 1.0, 0.1, 0) == 0.1


def test_double_q_and_terminal_masking_match_a_loop() -> None:
    gen = torch.Generator().manual_seed(2)
    q_target, q_online = torch.randn(12, 5, generator=gen), torch.randn(12, 5, generator=gen)
    allowed = torch.rand(12, 5, generator=gen) > 0.4
    allowed[:, 0] = True  # stay is always available
    reward = torch.randn(12, generator=gen)
    terminated = torch.rand(12, generator=gen) > 0.6
    for double in (True, False):
        got = next_agent_values(q_target, q_online if double else None, allowed)
        for b in range(12):
            chooser = (q_online if double else q_target)[b]
            best = max((a for a in range(5) if allowed[b, a]), key=lambda a: float(chooser[a]))
            assert float(got[b]) == pytest.approx(float(q_target[b, best]))
    y = q_targets(reward, terminated, got, 0.9)
    for b in range(12):
        assert float(y[b]) == pytest.approx(float(reward[b]) + (0.0 if terminated[b] else 0.9 * float(got[b])))


def test_epsilon_greedy_draws_allowed_actions_at_the_rate() -> None:
    q = torch.tensor([[0.0, 5.0, 1.0, 2.0, 3.0]]).repeat(4000, 1)
    allowed = torch.tensor([[True, True, False, True, False]]).repeat(4000, 1)
    gen = torch.Generator().manual_seed(3)
    actions, log_prob = epsilon_greedy(q, allowed, 0.3, greedy=False, generator=gen)
    assert allowed.gather(1, actions[:, None]).all()
    assert (actions != 1).float().mean().item() == pytest.approx(0.3 * 2 / 3, abs=0.03)
    assert torch.allclose(log_prob[actions == 1].exp(), torch.tensor(0.7 + 0.1))
    greedy, _ = epsilon_greedy(q, allowed, 0.3, greedy=True, generator=gen)
    assert (greedy == 1).all()


# ---------------------------------------------------------------- the replay


def test_replay_is_bounded_and_samples_stored_rows() -> None:
    world = _world()  # batches of 6 x 3 = 18 transitions
    replay = EpisodeReplay(capacity=40, seed=0)
    batches = [world.next_batch() for _ in range(4)]
    for b in batches:
        replay.add(b)
        assert replay.transitions <= 40
    assert len(replay) == 2 and replay.transitions == 36
    samples = replay.sample(20, 4)
    assert len(samples) == 2 and sum(len(s.rows) for s in samples) == 20
    for s in samples:
        assert any(s.batch is b for b in batches[2:])  # only the newest two are kept
        assert (np.diff(s.rows) > 0).all() and s.rows.max() < s.batch.env_steps
    with pytest.raises(ConfigError, match="does not fit"):
        EpisodeReplay(capacity=10).add(batches[0])


def test_baseline_configs_fail_early() -> None:
    with pytest.raises(ConfigError, match="baselines.qmix.warmup_transitions"):
        QmixConfig(replay_transitions=100, warmup_transitions=200)
    with pytest.raises(ConfigError, match="baselines.mappo.ppo_epochs"):
        MappoConfig(ppo_epochs=0)
    with pytest.raises(ConfigError, match="unknown algorithm"):
        make_learner("dqn", Policy(MODEL, NONE), LearnerConfig(), LossConfig(), BaselineConfig())


# ---------------------------------------------------------------- the learners


@pytest.mark.parametrize("centralised", [True, False])
def test_mappo_update_learns_and_round_trips(centralised: bool) -> None:
    torch.manual_seed(0)
    learner = MappoLearner(Policy(MODEL, NONE, seed=0), MappoConfig(ppo_epochs=2, minibatches=2), seed=1,
                           centralised=centralised)
    world = _world()
    world.set_weights(learner.weights())
    batch = world.next_batch()
    assert (batch.order == 0).all()  # every agent its own group
    before = [p.detach().clone() for p in learner.policy.actor.parameters()]
    stats = learner.update(batch)
    assert not stats.dropped and stats.version == 1
    assert {"actor", "entropy", "value"} <= set(stats.losses) and all(np.isfinite(list(stats.losses.values())))
    assert any(not torch.equal(a, b) for a, b in zip(before, learner.policy.actor.parameters()))
    assert float(learner.value_norm.debias) > 0
    buffer = io.BytesIO()
    torch.save(learner.state_dict(), buffer)
    buffer.seek(0)
    other = MappoLearner(Policy(MODEL, NONE, seed=5), MappoConfig(), seed=9, centralised=centralised)
    other.load_state_dict(torch.load(buffer, weights_only=True))
    assert other.version == 1 and torch.equal(other.value_norm.mean, learner.value_norm.mean)
    assert all(torch.equal(a, b) for a, b in zip(other.value_net.parameters(), learner.value_net.parameters()))
    stale = dataclasses.replace(batch, policy_version=-10)
    assert learner.update(stale).dropped


@pytest.mark.parametrize("vdn", [False, True])
def test_qmix_update_uses_the_replay_and_publishes_epsilon(vdn: bool) -> None:
    torch.manual_seed(0)
    config = QmixConfig(replay_transitions=60, batch_rows=9, segments_per_step=2, replay_ratio=1.0,
                        warmup_transitions=30, target_update_episodes=2, epsilon_anneal_steps=100, vdn=vdn)
    learner = QmixLearner(Policy(MODEL, NONE, seed=0), config, seed=1)
    world = _world()
    world.set_weights(learner.weights())
    assert world.policy.q_epsilon == 1.0  # the weights carry the acting rule
    first = learner.update(world.next_batch())
    assert "td" not in first.losses  # 18 transitions < warmup
    before = [p.detach().clone() for p in learner.policy.critic.parameters()]
    second = world.next_batch()
    terminated = np.zeros_like(second.terminated)
    terminated[1, 0] = terminated[4, 2] = True  # two episodes end in this batch: the target period (2) is reached
    stats = learner.update(dataclasses.replace(second, terminated=terminated))
    assert np.isfinite(stats.losses["td"]) and learner.grad_steps == 2  # 18 transitions x ratio 1 / 9 rows
    assert learner.episodes == 2
    assert any(not torch.equal(a, b) for a, b in zip(before, learner.policy.critic.parameters()))
    # a hard target update once 2 episodes have run: the target equals the online networks now
    assert all(torch.equal(a, b) for a, b in zip(learner.target.critic.parameters(), learner.policy.critic.parameters()))
    learner.update(world.next_batch())  # no episode ends: the target stays behind the updated online networks
    assert any(not torch.equal(a, b) for a, b in zip(learner.target.critic.parameters(),
                                                     learner.policy.critic.parameters()))
    assert stats.losses["epsilon"] == pytest.approx(epsilon_schedule(36, 1.0, 0.05, 100))
    for _ in range(2):
        learner.update(world.next_batch())
    assert learner.replay.transitions <= 60
    world.set_weights(learner.weights())
    assert world.policy.q_epsilon == pytest.approx(epsilon_schedule(90, 1.0, 0.05, 100))
    batch = world.next_batch()  # acts epsilon-greedily on Q, every agent its own group
    assert (batch.order == 0).all() and np.isfinite(batch.log_prob).all()
    greedy = policy_from_bytes(learner.weights())[0]
    obs = world.core.observe()
    out = greedy.act(obs.grid, obs.box_mask, world.core.state().agent_pos, greedy=True)
    out2 = greedy.act(obs.grid, obs.box_mask, world.core.state().agent_pos, greedy=True)
    assert np.array_equal(out.actions, out2.actions)  # greedy on Q is deterministic
    buffer = io.BytesIO()
    torch.save(learner.state_dict(), buffer)
    buffer.seek(0)
    other = QmixLearner(Policy(MODEL, NONE, seed=4), config, seed=2)
    other.load_state_dict(torch.load(buffer, weights_only=True))
    assert other.env_steps == learner.env_steps and other.policy.q_epsilon == learner.policy.q_epsilon
    assert (other.episodes, other.target_episodes, other.step_credit) == (2, 2, learner.step_credit)


def test_gradient_steps_earned_carries_the_fraction() -> None:
    credit, taken = 0.0, []
    for _ in range(8):
        steps, credit = gradient_steps_earned(credit, 100, 32.0, 1_024)  # 3.125 steps per batch
        taken.append(steps)
    assert taken == [3, 3, 3, 3, 3, 3, 3, 4] and credit == pytest.approx(0.0, abs=1e-9)  # 8 x 3.125 = 25 in all


def test_the_learners_actor_is_the_one_the_workers_sampled_from() -> None:
    """At the version that sampled a batch, MAPPO's recomputed log-probabilities equal the behaviour ones
    (PPO ratio 1): the per-agent views act and learn with the same networks."""
    from learner.agent_nets import actor_logits
    from learner.networks.actor import action_log_prob

    torch.manual_seed(0)
    learner = MappoLearner(Policy(MODEL, NONE, seed=0), MappoConfig(), seed=1)
    world = _world(n_envs=2, steps=5)
    world.set_weights(learner.weights())
    batch = world.next_batch()
    grid = torch.from_numpy(batch.grid[:-1].reshape(-1, *batch.grid.shape[3:]))
    box_mask = torch.from_numpy(batch.box_mask[:-1].reshape(-1, batch.box_mask.shape[-1]))
    with torch.no_grad():
        log_prob = action_log_prob(actor_logits(learner.policy, grid, box_mask),
                                   torch.from_numpy(batch.actions.reshape(-1)))
    assert torch.allclose(log_prob, torch.from_numpy(batch.log_prob.reshape(-1)), atol=1e-5)
