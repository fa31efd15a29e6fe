"""The learner: one SOS-MARL update from a trajectory batch (plain PyTorch, no Ray inside).

An update does, in order (docs/SERVICE.md, "The update"):

1. targets, without gradients: the target networks evaluate every next state
   s_{t+1} (for a truncated transition the final state of its episode, ``batch.final``)
   with the groups recorded there, decode the greedy joint action
   group by group (the max of paper eq. 3 approximated by greedy sequential
   decoding on the target critic), and mix Q_g into Q̄_tot(s_{t+1});
   TD(lambda) or n-step returns G_t follow (learner.advantages);
2. a pre-pass of the online networks at the sampled states: A^m = Q^m - V^m
   per agent, and the proximal log-probabilities pi_prox of the taken actions;
3. ``epochs`` passes of ``minibatches`` minibatches of environment states
   (whole groups stay together), each minimising
   PPO-clip + td_coef * TD + decomposition_coef * (Q^m -> V^{m+1})
   + aux_coef * eq. 1 - entropy_coef * entropy; with ``critic_epochs > epochs`` the extra
   passes train the critic-side terms only, and during the first ``actor_warmup_updates``
   updates no pass trains the actor (docs/LEARNING.md);
4. Polyak update of the targets, ``scoring_steps`` MSE steps of the scoring
   nets from the label replay, and the version counter advances.

Stale batches (policy lag = current version - batch version): beyond
``max_policy_lag`` they are dropped; below it, with ``StalePolicy.CORRECT``,
the actor loss is the decoupled PPO objective: the ratio is taken against
pi_prox (the weights at the start of this update) and each term is weighted
by the truncated importance weight min(rho_bar, pi_prox / pi_behaviour).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from common.seeds import Stream, stream_seed
from learner.advantages import (gae, lambda_returns, match_leader_scale, n_step_returns, normalise_advantages,
                                 sequential_advantages)
from learner.batch import TrajectoryBatch
from learner.config import AdvantageForm, LossConfig, ReturnTarget
from learner.critic_replay import CriticReplay, ReplayRows
from learner.losses import (
    anchor_loss,
    approx_kl,
    aux_state_loss,
    entropy_bonus,
    ppo_clip_loss,
    recursive_decomposition_loss,
    td_loss,
    value_loss,
)
from learner.networks.actor import action_log_prob
from learner.networks.mixer import make_target, update_target
from learner.phase_clock import PhaseClock
from learner.policy import Policy
from learner.precision import resolve
from learner.rows import Forward, StateRows, forward, scatter_flat, state_values
from learner.sequences import minibatch_rows
from learner.state_features import aux_state_targets
from learner.targets import TargetRequest, shared_target_pass
from learner.train_config import DecompositionTarget, LearnerConfig, StalePolicy
from learner.weights_io import policy_bytes


@dataclass(frozen=True)
class UpdateStats:
    """What one call of :meth:`Learner.update` did."""

    version: int
    """Policy version after the update."""
    lag: int
    """Policy lag of the batch."""
    dropped: bool
    """The batch was too stale and was not learned from."""
    seconds: float
    """Wall time of the update."""
    agent_steps: int
    """Agent-steps in the batch."""
    losses: dict[str, float] = field(default_factory=dict)
    """Mean of each loss over the minibatches."""
    phases: dict[str, float] = field(default_factory=dict)
    """Wall seconds of each part of the update (``learner.phase_clock``; empty for a dropped batch)."""


@dataclass(frozen=True)
class BatchTargets:
    """What every minibatch step of an update reads: the batch's rows and the targets of its pre-pass, computed
    once per update with the weights at its start (per agent flat [T*E*N], per state [T*E])."""

    data: StateRows
    actions: torch.Tensor
    """[T*E*N] the actions taken."""
    advantages: torch.Tensor
    """[T*E*N] the critic's Q^m - V^m."""
    gae_adv: torch.Tensor
    """[T*E*N] GAE of the team reward against each agent's value head."""
    value_targets: torch.Tensor
    """[T*E*N] the value head's targets (GAE + V)."""
    old_log_prob: torch.Tensor
    """[T*E*N] the ratio's denominator: pi_prox (stale batches corrected) or the behaviour policy."""
    rho: torch.Tensor
    """[T*E*N] the truncated importance weights of the decoupled PPO objective (ones without correction)."""
    returns: torch.Tensor
    """[T*E] the TD(lambda) (or n-step) targets of Q_tot."""
    box_feats: torch.Tensor
    """[T*E*N, 4] the auxiliary loss's box features."""


class Learner:
    """Owns the policy, its target copy and the optimisers; ``update`` learns from one batch."""

    def __init__(self, policy: Policy, config: LearnerConfig, loss: LossConfig, seed: int = 0) -> None:
        self.policy = policy
        self.config = config
        self.loss = loss
        self.precision = resolve(config.precision, policy.device)
        """The precision the passes run in (``config.precision`` decided for this device)."""
        self.target = make_target(policy)
        scoring = {id(p) for m in (policy.affect, policy.related) for p in m.parameters()}
        main = [p for p in policy.parameters() if id(p) not in scoring]
        # One fused kernel for all parameters: the per-tensor loop cost ~5x more per step (docs/PERFORMANCE.md).
        self.optimizer = torch.optim.Adam(main, lr=config.lr, fused=True)
        self.scoring_optimizer = torch.optim.Adam(
            [*policy.affect.parameters(), *policy.related.parameters()], lr=config.scoring_lr
        )
        self.version = 0
        self.updates = 0
        self.schedule_updates = 0  # updates the entropy schedule has counted (LossConfig.entropy_weight)
        self.lr_scale = 1.0  # the learning rate's scale (LearnerConfig.kl_target; 1 without it)
        self.rng = np.random.default_rng(seed)
        self.replay = CriticReplay(config.replay_batches, stream_seed(seed, Stream.CRITIC_REPLAY)) if config.replay_batches else None

    # ------------------------------------------------------------------ update

    def update(self, batch: TrajectoryBatch) -> UpdateStats:
        clock = PhaseClock()
        lag = self.version - batch.policy_version
        if lag > self.config.max_policy_lag:
            return UpdateStats(self.version, lag, True, clock.total(), batch.agent_steps)
        steps, n_envs, _ = batch.actions.shape
        data = StateRows.of(batch, self.policy.device, prepare=self.policy.prepare)
        sequence = self.config.sequence_length
        if sequence:  # every row's memory from the current weights, before any pass reads it
            data = data.refreshed(self.policy, steps, batch.final.step, batch.final.env, self.precision)
        actions_flat = data.tensor(batch.actions.reshape(-1).astype(np.int64))  # [T*E*N]
        behaviour = data.tensor(batch.log_prob.reshape(-1))  # [T*E*N]
        replayed = self._sample_replay(batch, data)
        clock.lap("prepare")

        with torch.no_grad():
            # One pass of the target networks for the TD(lambda) targets and every replay step's targets.
            # A truncated transition leads to its episode's final state (batch.final), not to row t + 1.
            next_rows = batch.next_rows()  # [T*E]
            requests = [TargetRequest(data, next_rows)] + [TargetRequest(r.data, r.next_rows) for r in replayed]
            next_q, *replay_next = shared_target_pass(self.target, requests, self._chooser, self.precision)
            next_q = next_q.reshape(steps, n_envs)
            clock.lap("targets")
            targets, q_tot_now = self._pre_pass(batch, data, actions_flat, behaviour, next_q)
            clock.lap("pre_pass")
        clock_updates = self.schedule_updates if self.config.lr_decay_after_curriculum else self.updates
        for group in self.optimizer.param_groups:
            group["lr"] = self.config.lr_at(clock_updates) * self.lr_scale

        totals: dict[str, float] = {}
        count, stopped = 0, False  # stopped: a minibatch's KL passed learner.kl_stop, the actor rests
        for epoch in range(self.config.passes):
            train_actor = epoch < self.config.epochs and self.updates >= self.config.actor_warmup_updates
            for rows in minibatch_rows(self.rng, steps, n_envs, self.config.minibatches, self.config.sequence_length):
                parts = self._minibatch_loss(targets, rows, train_actor and not stopped)
                stopped = stopped or bool(parts["actor_steps"] < 0.5 and train_actor)
                self._optimise(parts["total"])
                for name, value in parts.items():
                    totals[name] = totals.get(name, 0.0) + float(value.detach())
                count += 1
        losses = {name: value / count for name, value in totals.items()}
        self.lr_scale = self.config.adapt_lr_scale(self.lr_scale, losses["kl"])  # the next update's step size
        clock.lap("epochs")
        if replayed:
            replay_losses: dict[str, float] = {}
            for sample, following in zip(replayed, replay_next, strict=True):
                for name, value in self._replay_step(sample, following).items():
                    replay_losses[name] = replay_losses.get(name, 0.0) + float(value) / len(replayed)
            losses.update({f"replay_{name}": value for name, value in replay_losses.items()})
        clock.lap("replay")
        update_target(self.target, self.policy, self.config.target_update_rate)
        self.version += 1
        self.updates += 1
        if batch.scenario_starts or self.schedule_updates > 0 or not self.loss.entropy_decay_after_curriculum:
            self.schedule_updates += 1  # once started, the clock runs on whatever later batches hold
        losses["entropy_coef"] = self.loss.entropy_weight(self.schedule_updates, self.updates)
        losses["lr"] = self.optimizer.param_groups[0]["lr"]
        losses["q_tot_mean"] = float(q_tot_now.mean())
        losses["return_target_mean"] = float(targets.returns.mean())
        clock.lap("polyak")
        return UpdateStats(self.version, lag, False, clock.total(), batch.agent_steps, losses, clock.phases)

    def _pre_pass(self, batch: TrajectoryBatch, data: StateRows, actions_flat: torch.Tensor, behaviour: torch.Tensor,
                  next_q: torch.Tensor) -> tuple[BatchTargets, torch.Tensor]:
        """The targets every minibatch reads, from one pass of the current networks over the batch (under
        no_grad; ``next_q`` [T, E]: Q̄_tot of each row's next state from the shared target pass); also Q_tot of
        the taken joint actions [T, E] (a reported figure)."""
        steps, n_envs, n_agents = batch.actions.shape
        now_rows, next_rows = np.arange(steps * n_envs), batch.next_rows()  # [T*E] each
        pre = forward(self.policy, data, now_rows, actions_flat, self.config.critic_trains_encoder, self.precision)
        q_tot_now = pre.q_tot.reshape(steps, n_envs)
        truncated = data.tensor(batch.truncated)
        terminated = data.tensor(batch.terminated)
        returns = self._returns(data.tensor(batch.reward), next_q, terminated, terminated | truncated)
        adv_gk = sequential_advantages(pre.q_taken, pre.values)
        prox_gk = action_log_prob(pre.logits, pre.actions)
        flat_size = steps * n_envs * n_agents
        advantages = scatter_flat(adv_gk, pre, flat_size)  # [T*E*N]
        prox = scatter_flat(prox_gk, pre, flat_size)  # [T*E*N]
        # Return-based advantage: GAE of the team reward against each agent's value head.
        v_now = scatter_flat(pre.value, pre, flat_size).reshape(steps, n_envs, n_agents)
        # One pass for the states after the batch (row T) and the final states of truncated episodes.
        tail = np.concatenate([now_rows[-n_envs:] + n_envs, next_rows[batch.truncated.reshape(-1)]])
        v_tail = state_values(self.policy, data, tail, self.precision).reshape(len(tail), n_agents)
        v_final = torch.zeros(steps * n_envs, n_agents, device=data.device)
        v_final[data.tensor(np.flatnonzero(batch.truncated.reshape(-1)))] = v_tail[n_envs:]
        team_reward = data.tensor(batch.reward)[..., None].expand(steps, n_envs, n_agents)
        gae_adv = gae(team_reward, torch.cat([v_now, v_tail[:n_envs].reshape(1, n_envs, n_agents)]), terminated,
                      truncated, self.loss.gamma, self.loss.gae_lambda,
                      v_final.reshape(steps, n_envs, n_agents))  # [T, E, N]
        value_targets = (gae_adv + v_now).reshape(-1)  # [T*E*N]
        gae_adv = gae_adv.reshape(-1)
        box_feats = data.box_features(data.tensor(now_rows))  # [T*E*N, 4]
        correct = self.config.stale_policy is StalePolicy.CORRECT
        rho = torch.exp(prox - behaviour).clamp(max=self.config.rho_bar) if correct else torch.ones_like(prox)
        old_log_prob = prox if correct else behaviour
        return BatchTargets(data, actions_flat, advantages, gae_adv, value_targets, old_log_prob, rho,
                            returns.reshape(-1), box_feats), q_tot_now

    @property
    def _chooser(self) -> Policy | None:
        """The networks that pick the greedy next joint action of the targets (None: the target's own max)."""
        return self.policy if self.config.double_q else None

    def _sample_replay(self, batch: TrajectoryBatch, data: StateRows) -> list[ReplayRows]:
        """Store the fresh batch in the critic replay and draw this update's ``replay_steps`` minibatches."""
        if self.replay is None:
            return []
        self.replay.add(batch, data)
        cfg = self.config
        return [ReplayRows.of(self.replay.sample(cfg.replay_rows, cfg.replay_rewarded_fraction,
                                                 cfg.replay_penalised_fraction))
                for _ in range(cfg.replay_steps)]

    def _replay_step(self, sample: ReplayRows, following: torch.Tensor) -> dict[str, torch.Tensor]:
        """One critic-only step on replayed rows against one-step greedy targets of the target networks
        (``following`` [R]: Q̄_tot of each row's next state, from the update's shared target pass)."""
        target = sample.reward + self.loss.gamma * (~sample.terminated).float() * following
        trains_encoder = self.config.critic_trains_encoder and self.config.replay_trains_encoder
        fwd = forward(self.policy, sample.data, sample.rows, sample.actions, trains_encoder, self.precision)
        parts = self._critic_losses(fwd, target)
        self._optimise(self._critic_total(parts))
        return {name: value.detach() for name, value in parts.items()}

    def _critic_losses(self, fwd: Forward, target: torch.Tensor) -> dict[str, torch.Tensor]:
        """TD of Q_tot, the anchor of the group values (both towards ``target`` [len(rows)]) and the decomposition."""
        greedy = self.config.decomposition_target is DecompositionTarget.GREEDY
        return {
            "td": td_loss(fwd.q_tot, target),
            "anchor": anchor_loss(fwd.q_group, fwd.group_env, target),
            "decomposition": recursive_decomposition_loss(fwd.q_taken, fwd.q_max if greedy else fwd.values, fwd.mask),
        }

    def _critic_total(self, parts: dict[str, torch.Tensor]) -> torch.Tensor:
        cfg = self.loss
        return cfg.td_coef * parts["td"] + cfg.anchor_coef * parts["anchor"] + cfg.decomposition_coef * parts["decomposition"]

    def _optimise(self, total: torch.Tensor) -> None:
        """One Adam step of the main networks on ``total`` with global gradient clipping."""
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        torch.nn.utils.clip_grad_norm_(self.optimizer.param_groups[0]["params"], self.config.max_grad_norm)
        self.optimizer.step()

    def _returns(
        self, reward: torch.Tensor, next_values: torch.Tensor, terminated: torch.Tensor, episode_end: torch.Tensor
    ) -> torch.Tensor:
        cfg = self.loss
        if cfg.target is ReturnTarget.LAMBDA:
            return lambda_returns(reward, next_values, terminated, episode_end, cfg.gamma, cfg.td_lambda)
        return n_step_returns(reward, next_values, terminated, episode_end, cfg.gamma, cfg.n_step)

    def _minibatch_loss(self, targets: BatchTargets, rows: np.ndarray, train_actor: bool = True) -> dict[str, torch.Tensor]:
        """The SOS-MARL loss of the minibatch ``rows`` (state rows of the batch; windows with ``sequence_length``)
        and its parts."""
        t, data = targets, targets.data
        cfg = self.loss
        agents = data.tensor(data.agent_ids(rows))  # flat ids in batch
        fwd = forward(self.policy, data, rows, t.actions[agents], self.config.critic_trains_encoder,
                      self.precision, self.config.sequence_length)
        global_ids = agents[fwd.index]  # [G, K] ids into the whole batch
        mask = fwd.mask
        adv_critic, adv_gae = t.advantages[global_ids], t.gae_adv[global_ids]
        if cfg.normalise_advantages:
            adv_critic, adv_gae = normalise_advantages(adv_critic, mask), normalise_advantages(adv_gae, mask)
        adv = _actor_advantage(cfg, adv_critic, adv_gae, mask, cfg.leader_weight(self.schedule_updates))
        log_prob = action_log_prob(fwd.logits, fwd.actions)
        weight = t.rho[global_ids]
        actor = ppo_clip_loss(log_prob, t.old_log_prob[global_ids], adv * weight, mask, cfg.clip_eps)
        entropy = entropy_bonus(fwd.logits, mask)
        kl = approx_kl(log_prob, t.old_log_prob[global_ids], mask)
        # Early stopping (learner.kl_stop): a policy already this far from the batch's takes no actor step.
        train_actor = train_actor and not (0 < self.config.kl_stop < float(kl))
        critic = self._critic_losses(fwd, t.returns[data.tensor(rows)])
        value = value_loss(fwd.value, t.value_targets[global_ids], mask)
        pos = data.agent_pos[data.tensor(rows)].reshape(-1, 2)[fwd.index]  # [G, K, 2]
        aux_target = aux_state_targets(pos, t.box_feats[global_ids], mask)
        aux = aux_state_loss(fwd.aux, aux_target, mask)
        actor_on = float(train_actor)
        total = (
            actor_on * (actor - cfg.entropy_weight(self.schedule_updates, self.updates) * entropy)
            + self._critic_total(critic)
            + cfg.value_coef * value
            + cfg.aux_coef * aux
        )
        return {"total": total, "actor": actor, "entropy": entropy, "kl": kl, **critic, "value": value, "aux": aux,
                "actor_steps": total.new_tensor(actor_on)}

    # ------------------------------------------------------------------ weights and state

    def weights(self) -> bytes:
        """The current policy weights, tagged with the current version."""
        return policy_bytes(self.policy, self.version)

    def state_dict(self) -> dict[str, object]:
        """Everything a resumed learner needs; loadable with ``torch.load(weights_only=True)``."""
        return {
            "policy": self.policy.state_dict(),
            "target": self.target.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scoring_optimizer": self.scoring_optimizer.state_dict(),
            "version": self.version,
            "updates": self.updates,
            "schedule_updates": self.schedule_updates,
            "lr_scale": self.lr_scale,
            "rng": _rng_state(self.rng),
            "torch_rng": torch.get_rng_state(),
        }

    def load_state_dict(self, state: dict[str, object]) -> None:
        self.policy.load_state_dict(state["policy"])  # type: ignore[arg-type]
        self.target.load_state_dict(state["target"])  # type: ignore[arg-type]
        self.optimizer.load_state_dict(state["optimizer"])  # type: ignore[arg-type]
        self.scoring_optimizer.load_state_dict(state["scoring_optimizer"])  # type: ignore[arg-type]
        self.version = int(state["version"])  # type: ignore[arg-type]
        self.updates = int(state["updates"])  # type: ignore[arg-type]
        # Checkpoints written before the curriculum-aware schedule counted it from the first update.
        self.schedule_updates = int(state.get("schedule_updates", self.updates))  # type: ignore[arg-type]
        self.lr_scale = float(state.get("lr_scale", 1.0))  # type: ignore[arg-type]  # absent before learner.kl_target
        self.rng = _rng_from_state(state["rng"])  # type: ignore[arg-type]
        torch.set_rng_state(state["torch_rng"])  # type: ignore[arg-type]


def _actor_advantage(cfg: LossConfig, critic: torch.Tensor, returns: torch.Tensor, mask: torch.Tensor,
                     leader_weight: float | None = None) -> torch.Tensor:
    """The actor's advantage [G, K] from the critic's Q^m - V^m and the GAE one (both [G, K], mask [G, K]);
    ``leader_weight`` is beta, the leaders' GAE share (``LossConfig.leader_weight`` of the entropy clock;
    None: ``cfg.leader_gae_weight``)."""
    if leader_weight is None:
        leader_weight = cfg.leader_gae_weight
    form = cfg.advantage
    if form is AdvantageForm.CRITIC:
        return critic
    if form is AdvantageForm.GAE:
        return returns
    if form is AdvantageForm.MIX:
        return cfg.advantage_mix * returns + (1.0 - cfg.advantage_mix) * critic
    last = torch.zeros_like(mask)  # SEQUENTIAL: the last valid position of each group decides last
    last.scatter_(1, (mask.long().sum(1, keepdim=True) - 1).clamp(min=0), True)
    last &= mask
    if cfg.match_leader_scale:
        critic = match_leader_scale(critic, returns, mask & ~last, last)
    if leader_weight > 0:
        critic = leader_weight * returns + (1.0 - leader_weight) * critic
    return torch.where(last, returns, critic)


def _rng_state(rng: np.random.Generator) -> dict[str, object]:
    # numpy's PCG64 state is a dict of ints: safe for weights_only loading (no pickled objects).
    state = rng.bit_generator.state
    return {"bit_generator": state["bit_generator"], "state": dict(state["state"]),
            "has_uint32": state["has_uint32"], "uinteger": state["uinteger"]}


def _rng_from_state(state: dict[str, object]) -> np.random.Generator:
    rng = np.random.default_rng()
    rng.bit_generator.state = state
    return rng
