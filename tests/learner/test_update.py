"""The learner update in-process on real batches from the world (``tests/learner/world_batches.py``)."""

from __future__ import annotations

import dataclasses
import io

import numpy as np
import pytest
import torch

from learner.config import GroupingConfig, GroupingMode, LossConfig, ModelConfig, ReturnTarget
from learner.policy import Policy
from learner.train_config import LearnerConfig, StalePolicy
from learner.update import Learner
from tests.learner.world_batches import WorldRollout, recomputed_log_probs

MODEL = ModelConfig(embed_dim=16, num_heads=2, env_cnn_channels=(4, 8), box_cnn_channels=(4, 8), mixer_hidden=8, state_dim=16, scoring_hidden=8)
GROUPING = GroupingConfig(mode=GroupingMode.SINGLE)


def _world(seed: int = 1, n_envs: int = 3, steps: int = 6) -> WorldRollout:
    return WorldRollout(MODEL, GROUPING, n_envs=n_envs, steps=steps, seed=seed)


def _learner(**changes: object) -> Learner:
    torch.manual_seed(0)
    config = LearnerConfig(epochs=2, minibatches=2).replace(**changes)
    return Learner(Policy(MODEL, GROUPING, seed=0), config, LossConfig(), seed=3)


def test_update_learns_and_advances_version() -> None:
    learner = _learner()
    world = _world()
    world.set_weights(learner.weights())
    batch = world.next_batch()
    before = [p.detach().clone() for p in learner.policy.actor.parameters()]
    stats = learner.update(batch)
    assert not stats.dropped and stats.version == 1 and stats.lag == 0
    assert set(stats.losses) >= {"actor", "td", "decomposition", "aux", "entropy", "total"}
    assert all(np.isfinite(v) for v in stats.losses.values())
    assert any(not torch.equal(a, b) for a, b in zip(before, learner.policy.actor.parameters()))
    assert world.set_weights(learner.weights()) == 1


def test_td_loss_falls_on_a_fixed_batch() -> None:
    learner = _learner(lr=3e-3)
    world = _world(n_envs=4, steps=8)
    world.set_weights(learner.weights())
    batch = world.next_batch()
    first = learner.update(batch).losses["td"]
    for _ in range(15):
        last = learner.update(dataclasses.replace(batch, policy_version=learner.version)).losses["td"]
    assert last < first


def test_stale_batches_are_dropped_beyond_the_lag_bound() -> None:
    learner = _learner(max_policy_lag=1)
    world = _world()
    world.set_weights(learner.weights())
    batch = world.next_batch()  # sampled with version 0
    learner.update(batch)
    assert learner.update(batch).lag == 1  # lag 1 is allowed
    stats = learner.update(batch)  # lag 2 > 1
    assert stats.dropped and stats.version == 2 and stats.lag == 2


@pytest.mark.parametrize("stale", [StalePolicy.CORRECT, StalePolicy.DROP])
def test_both_stale_policies_and_nstep_targets_run(stale: StalePolicy) -> None:
    torch.manual_seed(0)
    loss = LossConfig(target=ReturnTarget.NSTEP, n_step=2)
    learner = Learner(Policy(MODEL, GROUPING, seed=0), LearnerConfig(epochs=1, stale_policy=stale), loss, seed=0)
    world = _world()
    world.set_weights(learner.weights())
    batch = world.next_batch()
    learner.update(batch)
    stats = learner.update(batch)  # lag 1: corrected (or used as is)
    assert not stats.dropped and np.isfinite(stats.losses["actor"])


def test_resumed_learner_makes_the_same_next_update() -> None:
    # The critic replay is not checkpointed (docs/SERVICE.md: it refills from the next batches), so the
    # bit-identical next update holds without it.
    world = _world()
    a = _learner(replay_batches=0, replay_steps=0)
    world.set_weights(a.weights())
    b1, b2 = world.next_batch(), world.next_batch()
    a.update(b1)
    buffer = io.BytesIO()
    torch.save(a.state_dict(), buffer)
    buffer.seek(0)
    b = _learner(replay_batches=0, replay_steps=0)
    b.load_state_dict(torch.load(buffer, weights_only=True))
    sa, sb = a.update(b2), b.update(b2)
    assert sa.version == sb.version == 2
    assert sa.losses == sb.losses
    for pa, pb in zip(a.policy.parameters(), b.policy.parameters()):
        assert torch.equal(pa, pb)


def _actor_params(learner: Learner) -> list[torch.Tensor]:
    return [p.detach().clone() for p in learner.policy.actor.parameters()]


def test_actor_warmup_freezes_the_actor_but_trains_the_critic() -> None:
    learner = _learner(actor_warmup_updates=1)
    world = _world()
    world.set_weights(learner.weights())
    batch = world.next_batch()
    actor_before = _actor_params(learner)
    critic_before = [p.detach().clone() for p in learner.policy.critic.parameters()]
    learner.update(batch)  # update 0: inside the warm-up
    assert all(torch.equal(a, b) for a, b in zip(actor_before, learner.policy.actor.parameters()))
    assert any(not torch.equal(a, b) for a, b in zip(critic_before, learner.policy.critic.parameters()))
    learner.update(dataclasses.replace(batch, policy_version=learner.version))  # update 1: the actor trains
    assert any(not torch.equal(a, b) for a, b in zip(actor_before, learner.policy.actor.parameters()))


def test_extra_critic_epochs_run_critic_only_passes() -> None:
    world = _world()
    plain, extra = _learner(epochs=1), _learner(epochs=1, critic_epochs=3)
    world.set_weights(plain.weights())
    batch = world.next_batch()
    a, b = plain.update(batch), extra.update(batch)
    assert extra.config.passes == 3 and plain.config.passes == 1
    assert a.losses["td"] != b.losses["td"]  # the later passes see a critic already moved by the first
    fresh = _learner(epochs=1)  # the same initial weights (seeded)

    def critic_moved(learner: Learner) -> float:
        pairs = zip(learner.policy.critic.parameters(), fresh.policy.critic.parameters())
        return sum(float((p.detach() - q.detach()).abs().sum()) for p, q in pairs)

    assert critic_moved(extra) > critic_moved(plain) > 0


def test_new_learner_options_are_validated() -> None:
    from learner.config import ConfigError

    with pytest.raises(ConfigError, match="critic_epochs"):
        LearnerConfig(critic_epochs=-1)
    with pytest.raises(ConfigError, match="actor_warmup_updates"):
        LearnerConfig(actor_warmup_updates=-2)


def test_double_q_targets_evaluate_the_online_choice_with_the_target_networks() -> None:
    from learner.networks.critic import group_q, taken_q
    from learner.rows import StateRows
    from learner.targets import greedy_next_q_tot

    learner = _learner()
    batch = _world().next_batch()
    data, rows = StateRows.of(batch, prepare=learner.policy.prepare), np.arange(batch.n_envs * 3)
    grid = data.grid[torch.from_numpy(rows)].flatten(0, 1)
    box_mask = data.box_mask[torch.from_numpy(rows)].flatten(0, 1)
    # Identical online and target networks pick the same joint action: double Q changes nothing.
    same = greedy_next_q_tot(learner.target, data, rows, learner.policy)
    assert torch.allclose(same, greedy_next_q_tot(learner.target, data, rows), atol=1e-6)
    # Different online networks: the target value of the joint action the online critic decodes greedily.
    with torch.no_grad():
        for p in learner.policy.parameters():
            p.add_(0.5 * torch.randn_like(p))
    x = data.inputs(rows)
    with torch.no_grad():
        online = learner.policy.group_encoder(learner.policy.obs_encoder(grid, box_mask)[x.index], x.mask)
        allowed = learner.policy.available_actions(grid, x.index)
        choice, _ = learner.policy.critic.greedy_decode(online, x.mask, allowed)
        tgt = learner.target
        memory = tgt.group_encoder(tgt.obs_encoder(grid, box_mask)[x.index], x.mask)
        q = taken_q(tgt.critic(memory, x.mask, choice), choice)
        expected = tgt.mix(group_q(q, x.mask), memory, x.mask, torch.from_numpy(x.gi.group_env), data.entities(x.rows))
    double = greedy_next_q_tot(learner.target, data, rows, learner.policy)
    assert torch.allclose(double, expected, atol=1e-6)
    # ... and differs from the target's own greedy choice
    assert not torch.allclose(double, greedy_next_q_tot(learner.target, data, rows), atol=1e-4)


def test_double_q_updates_run() -> None:
    learner = _learner(double_q=True)
    stats = learner.update(_world().next_batch())
    assert not stats.dropped and all(np.isfinite(v) for v in stats.losses.values())


def test_entropy_schedule_starts_when_the_curriculum_is_done() -> None:
    loss = LossConfig(entropy_coef=0.03, entropy_coef_final=0.01, entropy_decay_updates=2,
                      entropy_decay_after_curriculum=True)
    torch.manual_seed(0)
    learner = Learner(Policy(MODEL, GROUPING, seed=0), LearnerConfig(epochs=1, minibatches=1), loss, seed=3)
    world = _world()
    coefs = []
    for starts in (False, False, True, False, True):
        world.set_weights(learner.weights())
        batch = dataclasses.replace(world.next_batch(), scenario_starts=starts)
        coefs.append(learner.update(batch).losses["entropy_coef"])
    # held at the start value through the curriculum batches, then counted on every later batch
    assert coefs == pytest.approx([0.03, 0.03, 0.02, 0.01, 0.01])
    fresh = Learner(Policy(MODEL, GROUPING, seed=0), LearnerConfig(epochs=1, minibatches=1), loss, seed=3)
    fresh.load_state_dict(learner.state_dict())
    assert fresh.schedule_updates == learner.schedule_updates == 3
    # the old behaviour: counted from the first update
    eager = Learner(Policy(MODEL, GROUPING, seed=0), LearnerConfig(epochs=1, minibatches=1),
                    loss.replace(entropy_decay_after_curriculum=False), seed=3)
    world.set_weights(eager.weights())
    assert eager.update(dataclasses.replace(world.next_batch(), scenario_starts=False)).losses["entropy_coef"] == pytest.approx(0.02)


def test_learning_rate_decays_linearly_to_its_floor_and_resumes() -> None:
    config = LearnerConfig(lr=1e-3, lr_decay_updates=4, lr_final_fraction=0.25)
    assert [config.lr_at(u) for u in (0, 2, 4, 9)] == pytest.approx([1e-3, 6.25e-4, 2.5e-4, 2.5e-4])
    assert LearnerConfig(lr=1e-3).lr_at(10**6) == 1e-3  # no decay by default
    late = LearnerConfig(lr=1e-3, lr_decay_updates=4, lr_final_fraction=0.25, lr_decay_start=10)
    assert [late.lr_at(u) for u in (0, 10, 12, 14, 99)] == pytest.approx([1e-3, 1e-3, 6.25e-4, 2.5e-4, 2.5e-4])
    from learner.config import ConfigError

    with pytest.raises(ConfigError, match="lr_final_fraction"):
        LearnerConfig(lr_final_fraction=0.0)
    learner = _learner(lr=1e-3, lr_decay_updates=2, lr_final_fraction=0.5)
    world = _world()
    used = []
    for _ in range(3):
        world.set_weights(learner.weights())
        used.append(learner.update(world.next_batch()).losses["lr"])
    assert used == pytest.approx([1e-3, 7.5e-4, 5e-4])
    # a resumed learner goes on from the update count it saved
    fresh = _learner(lr=1e-3, lr_decay_updates=2, lr_final_fraction=0.5)
    fresh.load_state_dict(learner.state_dict())
    world.set_weights(fresh.weights())
    assert fresh.update(world.next_batch()).losses["lr"] == pytest.approx(5e-4)


def test_learning_rate_decay_after_the_curriculum_waits_for_the_scenarios_own_starts() -> None:
    learner = _learner(lr=1e-3, lr_decay_updates=2, lr_final_fraction=0.5, lr_decay_after_curriculum=True)
    world = _world()
    used = []
    for scenario_starts in (False, False, True, False, True):  # the clock starts at the first scenario batch
        world.set_weights(learner.weights())
        batch = dataclasses.replace(world.next_batch(), scenario_starts=scenario_starts)
        used.append(learner.update(batch).losses["lr"])
    assert used == pytest.approx([1e-3, 1e-3, 1e-3, 7.5e-4, 5e-4])


def test_the_kl_target_shrinks_the_step_after_a_fast_update_and_grows_it_back_within_bounds() -> None:
    config = LearnerConfig(kl_target=0.02, kl_adapt_factor=2.0, lr_final_fraction=0.25)
    assert config.adapt_lr_scale(1.0, 0.041) == 0.5 and config.adapt_lr_scale(0.5, 0.05) == 0.25
    assert config.adapt_lr_scale(0.25, 1.0) == 0.25  # the floor: lr_final_fraction of the schedule's rate
    assert config.adapt_lr_scale(0.5, 0.02) == 0.5 and config.adapt_lr_scale(0.5, 0.039) == 0.5  # the band holds
    assert config.adapt_lr_scale(0.25, 0.009) == 0.5 and config.adapt_lr_scale(0.75, 0.0) == 1.0  # the ceiling: 1
    assert LearnerConfig().adapt_lr_scale(0.7, 5.0) == 0.7  # off by default
    # In the learner: every update moves the policy by more than twice a tiny target, so each next rate is
    # the previous one over the factor, down to the floor, and a resumed learner keeps its scale.
    learner = _learner(lr=1e-3, kl_target=1e-9, kl_adapt_factor=2.0, lr_final_fraction=0.25)
    world = _world()
    used = []
    for _ in range(4):
        world.set_weights(learner.weights())
        stats = learner.update(world.next_batch())
        assert stats.losses["kl"] > 2e-9
        used.append(stats.losses["lr"])
    assert used == pytest.approx([1e-3, 5e-4, 2.5e-4, 2.5e-4])
    fresh = _learner(lr=1e-3, kl_target=1e-9, kl_adapt_factor=2.0, lr_final_fraction=0.25)
    fresh.load_state_dict(learner.state_dict())
    world.set_weights(fresh.weights())
    assert fresh.update(world.next_batch()).losses["lr"] == pytest.approx(2.5e-4)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device (cluster.learner_num_gpus: 1)")
def test_update_runs_on_the_learners_device() -> None:
    torch.manual_seed(0)
    policy = Policy(MODEL, GROUPING, seed=0).to("cuda")
    learner = Learner(policy, LearnerConfig(epochs=1, minibatches=2, double_q=True), LossConfig(), seed=3)
    world = _world()
    for _ in range(2):  # the second update also runs the critic replay on replayed batches
        world.set_weights(learner.weights())
        stats = learner.update(world.next_batch())
        assert not stats.dropped and all(np.isfinite(v) for v in stats.losses.values())
    assert all(p.device.type == "cuda" for p in learner.policy.parameters())


def test_a_truncated_transition_is_bootstrapped_from_the_state_its_episode_ended_in() -> None:
    from env_server.scenarios import get_scenario
    from learner.rows import StateRows
    from learner.targets import greedy_next_q_tot

    scenario = dataclasses.replace(get_scenario("close-1b2a-10"), max_steps=3)
    batch = WorldRollout(MODEL, GROUPING, scenario, n_envs=2, steps=5, seed=1).next_batch()
    learner = _learner()
    data = StateRows.of(batch, prepare=learner.policy.prepare)
    cut = np.flatnonzero((batch.truncated & ~batch.terminated).reshape(-1))
    assert cut.size == batch.final.count > 0
    final_rows = batch.next_rows()[cut]
    # the rows the targets read for the truncated transitions hold the final states, not the next episode's start
    assert torch.equal(data.grid[torch.from_numpy(final_rows)], torch.from_numpy(batch.final.grid))
    assert torch.equal(data.agent_pos[torch.from_numpy(final_rows)], torch.from_numpy(batch.final.agent_pos).long())
    restart = batch.agent_pos.reshape(-1, *batch.agent_pos.shape[2:])[cut + batch.n_envs]
    assert not np.array_equal(restart, batch.final.agent_pos)
    q_final = greedy_next_q_tot(learner.target, data, final_rows)
    q_restart = greedy_next_q_tot(learner.target, data, cut + batch.n_envs)
    assert not torch.allclose(q_final, q_restart)
    stats = learner.update(batch)
    assert np.isfinite(stats.losses["td"])


@pytest.mark.parametrize("trains_encoder", [True, False])
def test_replay_steps_move_the_shared_encoders_only_when_asked(trains_encoder: bool) -> None:
    from learner.rows import StateRows
    from learner.targets import TargetRequest, shared_target_pass

    learner = _learner(replay_batches=2, replay_steps=1, replay_trains_encoder=trains_encoder)
    batch = _world().next_batch()
    data = StateRows.of(batch, prepare=learner.policy.prepare)
    (sample,) = learner._sample_replay(batch, data)
    (following,) = shared_target_pass(learner.target, [TargetRequest(sample.data, sample.next_rows)])
    encoder = [p.detach().clone() for p in learner.policy.obs_encoder.parameters()]
    critic = [p.detach().clone() for p in learner.policy.critic.parameters()]
    learner._replay_step(sample, following)
    moved = any(not torch.equal(a, b) for a, b in zip(encoder, learner.policy.obs_encoder.parameters()))
    assert moved is trains_encoder
    assert any(not torch.equal(a, b) for a, b in zip(critic, learner.policy.critic.parameters()))


def test_with_the_collision_mask_learning_recomputes_the_behaviour_log_probs() -> None:
    from learner.rows import StateRows

    model = MODEL.replace(mask_collisions=True)
    policy = Policy(model, GROUPING, seed=0)
    world = WorldRollout(model, GROUPING, n_envs=8, steps=12, seed=2)
    world.set_weights(Learner(policy, LearnerConfig(), LossConfig(), seed=3).weights())
    batch = world.next_batch()
    recomputed, behaviour = recomputed_log_probs(policy, StateRows.of(batch, policy.device, prepare=policy.prepare),
                                                 batch)
    assert torch.allclose(recomputed, behaviour, atol=1e-4)
    learner = Learner(Policy(model, GROUPING, seed=0), LearnerConfig(epochs=1, minibatches=1), LossConfig(), seed=3)
    assert all(np.isfinite(v) for v in learner.update(batch).losses.values())


def test_kl_early_stopping_rests_the_actor_for_the_rest_of_the_update_once_a_minibatch_passes_it() -> None:
    world = _world()
    loose, strict = _learner(kl_stop=1e9), _learner(kl_stop=1e-3)
    world.set_weights(loose.weights())
    batch = world.next_batch()
    # The first minibatch reads the weights the batch's proximal log-probs came from (KL about 0) and steps the
    # actor; with a large lr every later minibatch is far beyond 1e-3, so the strict learner rests its actor.
    for learner in (loose, strict):
        for group in learner.optimizer.param_groups:
            group["lr"] = 0.05
        learner.config = learner.config.replace(lr=0.05, lr_decay_updates=0)
    a, b = loose.update(batch), strict.update(batch)
    assert a.losses["actor_steps"] == 1.0
    assert b.losses["actor_steps"] == 0.25  # 1 of the 2 x 2 minibatch steps
    assert b.losses["kl"] > 1e-3
    off = _learner()
    assert off.update(batch).losses["actor_steps"] == 1.0  # 0 = off
