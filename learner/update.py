"""The learner: one SOS-MARL update from a trajectory batch (plain PyTorch, no Ray inside).

An update does, in order (docs/SERVICE.md, "The update"):

1. targets, without gradients: the target networks evaluate every next state
   s_{t+1} with the groups recorded there, decode the greedy joint action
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

from env_server.seeds import Stream, stream_seed
from learner.advantages import gae, lambda_returns, n_step_returns, normalise_advantages, sequential_advantages
from learner.batch import TrajectoryBatch
from learner.config import AdvantageForm, LossConfig, ReturnTarget
from learner.critic_replay import CriticReplay
from learner.grouping import GroupAssignment, GroupIndex, build_group_index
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
from learner.networks.action_mask import mask_logits
from learner.networks.actor import action_log_prob
from learner.networks.critic import expected_q, group_q, taken_q
from learner.networks.mixer import make_target, update_target
from learner.policy import Policy
from learner.state_features import EntitySets, aux_state_targets, entity_sets, nearest_box_features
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


@dataclass(frozen=True)
class _RowInputs:
    """The agents of some state rows, grouped: the start of every forward pass."""

    rows: torch.Tensor  # int64 [R] state rows
    gi: GroupIndex
    index: torch.Tensor  # int64 [G, K] flat agent ids within the rows
    mask: torch.Tensor  # bool [G, K]
    grid: torch.Tensor  # uint8 [R * N, C, 11, 11]
    box_mask: torch.Tensor  # bool [R * N, x]


@dataclass(frozen=True)
class _Rows:
    """Torch views of a batch with (t, e) flattened into state rows r = t * E + e (T + 1 rows)."""

    grid: torch.Tensor  # uint8 [R, N, C, 11, 11]
    box_mask: torch.Tensor  # bool [R, N, x]
    agent_pos: torch.Tensor  # int64 [R, N, 2]
    last_action: torch.Tensor  # int64 [R, N]
    box_pos: torch.Tensor  # int64 [R, M, 2]
    delivered: torch.Tensor  # bool [R, M]
    potential: torch.Tensor  # int64 [R, M]
    group_id: np.ndarray  # int64 [R, N]
    order: np.ndarray  # int64 [R, N]
    height: int
    width: int
    device: torch.device = torch.device("cpu")
    """Where the learner's networks live: every tensor an update builds is put there."""

    @staticmethod
    def of(batch: TrajectoryBatch, device: torch.device | None = None) -> _Rows:
        device = torch.device("cpu") if device is None else device

        def flat(x: np.ndarray) -> np.ndarray:
            return x.reshape(x.shape[0] * x.shape[1], *x.shape[2:])

        def put(x: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(flat(x)).to(device)

        return _Rows(
            grid=put(batch.grid),
            box_mask=put(batch.box_mask),
            agent_pos=put(batch.agent_pos.astype(np.int64)),
            last_action=put(batch.last_action.astype(np.int64)),
            box_pos=put(batch.box_pos.astype(np.int64)),
            delivered=put(batch.delivered),
            potential=put(batch.potential.astype(np.int64)),
            group_id=flat(batch.group_id),
            order=flat(batch.order),
            height=batch.height,
            width=batch.width,
            device=device,
        )

    def tensor(self, x: np.ndarray) -> torch.Tensor:
        """``x`` as a tensor on the learner's device (group indices are built on the CPU, in numpy)."""
        return torch.from_numpy(np.ascontiguousarray(x)).to(self.device)

    def groups(self, rows: np.ndarray) -> GroupIndex:
        """Group index over the agents of ``rows`` (flat agent b = position in rows * N + i)."""
        gid, order = self.group_id[rows], self.order[rows]
        return build_group_index(GroupAssignment(gid, order, np.zeros(gid.shape, np.float32)))

    def inputs(self, rows: np.ndarray) -> _RowInputs:
        """What every pass over the agents of state ``rows`` starts from: groups and flat observations."""
        rows_t = self.tensor(rows)
        gi = self.groups(rows)
        return _RowInputs(
            rows=rows_t, gi=gi, index=self.tensor(gi.index), mask=self.tensor(gi.mask),
            grid=self.grid[rows_t].flatten(0, 1), box_mask=self.box_mask[rows_t].flatten(0, 1),
        )

    def entities(self, rows: torch.Tensor) -> EntitySets:
        return entity_sets(
            self.agent_pos[rows], self.last_action[rows], self.box_pos[rows],
            self.delivered[rows], self.potential[rows], self.height, self.width,
        )

    def box_features(self, rows: torch.Tensor) -> torch.Tensor:
        """float [len(rows) * N, 4]: nearest-box features of each agent (aux targets)."""
        feats = nearest_box_features(
            self.agent_pos[rows], self.box_pos[rows], self.delivered[rows], self.potential[rows],
            self.height, self.width,
        )
        return feats.reshape(-1, feats.shape[-1])


@dataclass(frozen=True)
class _Forward:
    """Online outputs for the agents of some state rows, in group layout [G, K]."""

    gi: GroupIndex
    index: torch.Tensor  # int64 [G, K] flat agent ids within the rows
    mask: torch.Tensor  # bool [G, K]
    actions: torch.Tensor  # int64 [G, K]
    logits: torch.Tensor  # [G, K, A]
    q_taken: torch.Tensor  # [G, K] Q^m
    values: torch.Tensor  # [G, K] V^m
    q_max: torch.Tensor  # [G, K] max_a Q(o, a_{1:m-1}, a)
    q_tot: torch.Tensor  # [len(rows)]
    q_group: torch.Tensor  # [G] Q_g = Q^k
    group_env: torch.Tensor  # int64 [G] position of each group's state in rows
    value: torch.Tensor  # [G, K] value head V(o_g)_m
    aux: torch.Tensor  # [G, K, F]
    encoded: torch.Tensor  # [G, K, d]


def _forward(
    policy: Policy, data: _Rows, rows: np.ndarray, actions_flat: torch.Tensor, critic_trains_encoder: bool = False
) -> _Forward:
    """Teacher-forced pass of ``policy`` over the agents of state ``rows`` with taken actions [len(rows)*N]."""
    x = data.inputs(rows)
    gi, index, mask = x.gi, x.index, x.mask
    actions = actions_flat[index].masked_fill(~mask, 0)  # [G, K]
    ev = policy.evaluate(x.grid, x.box_mask, index, mask, actions, critic_trains_encoder=critic_trains_encoder)
    q_taken = taken_q(ev.q, actions)
    values = expected_q(ev.q, torch.softmax(ev.logits, dim=-1))
    q_group = group_q(q_taken, mask)  # [G]: Q_g = Q^k
    critic_memory = ev.encoded if critic_trains_encoder else ev.encoded.detach()
    group_env = data.tensor(gi.group_env)
    q_tot = policy.mix(q_group, critic_memory, mask, group_env, data.entities(x.rows))
    q_max = mask_logits(ev.q, ev.allowed).max(dim=-1).values  # over the available actions only
    return _Forward(gi, index, mask, actions, ev.logits, q_taken, values, q_max, q_tot, q_group, group_env,
                    ev.value, ev.aux, ev.encoded)


@torch.no_grad()
def _state_values(policy: Policy, data: _Rows, rows: np.ndarray) -> torch.Tensor:
    """Value head V [len(rows) * N] of every agent of state ``rows`` (flat agent layout)."""
    x = data.inputs(rows)
    value = policy.state_values(x.grid, x.box_mask, x.index, x.mask)
    out = torch.zeros(len(rows) * data.grid.shape[1], device=data.device)
    out[x.index[x.mask]] = value[x.mask]
    return out


@torch.no_grad()
def greedy_next_q_tot(target: Policy, data: _Rows, rows: np.ndarray, online: Policy | None = None) -> torch.Tensor:
    """Q̄_tot [len(rows)] of the target networks at a greedy sequential joint action.

    With ``online`` (double Q-learning, van Hasselt et al. 2016) the online critic picks the joint action
    and the target networks evaluate it; without it the target critic both picks and evaluates (the max,
    whose noise biases the targets upwards)."""
    x = data.inputs(rows)
    codes = target.obs_encoder(x.grid, x.box_mask)
    encoded = target.group_encoder(codes[x.index], x.mask)  # [G, K, d]
    allowed = target.available_actions(x.grid, x.index)
    if online is None:
        actions, q_all = target.critic.greedy_decode(encoded, x.mask, allowed)
    else:
        online_encoded = online.group_encoder(online.obs_encoder(x.grid, x.box_mask)[x.index], x.mask)
        actions, _ = online.critic.greedy_decode(online_encoded, x.mask, allowed)
        q_all = target.critic(encoded, x.mask, actions)  # [G, K, A], teacher-forced on the online choice
    q_group = group_q(taken_q(q_all, actions), x.mask)
    return target.mix(q_group, encoded, x.mask, data.tensor(x.gi.group_env), data.entities(x.rows))


class Learner:
    """Owns the policy, its target copy and the optimisers; ``update`` learns from one batch."""

    def __init__(self, policy: Policy, config: LearnerConfig, loss: LossConfig, seed: int = 0) -> None:
        self.policy = policy
        self.config = config
        self.loss = loss
        self.target = make_target(policy)
        scoring = {id(p) for m in (policy.affect, policy.related) for p in m.parameters()}
        main = [p for p in policy.parameters() if id(p) not in scoring]
        self.optimizer = torch.optim.Adam(main, lr=config.lr)
        self.scoring_optimizer = torch.optim.Adam(
            [*policy.affect.parameters(), *policy.related.parameters()], lr=config.scoring_lr
        )
        self.version = 0
        self.updates = 0
        self.schedule_updates = 0  # updates the entropy schedule has counted (LossConfig.entropy_weight)
        self.rng = np.random.default_rng(seed)
        self.replay = CriticReplay(config.replay_batches, stream_seed(seed, Stream.CRITIC_REPLAY)) if config.replay_batches else None

    # ------------------------------------------------------------------ update

    def update(self, batch: TrajectoryBatch) -> UpdateStats:
        start = time.perf_counter()
        lag = self.version - batch.policy_version
        if lag > self.config.max_policy_lag:
            return UpdateStats(self.version, lag, True, time.perf_counter() - start, batch.agent_steps)
        steps, n_envs, n_agents = batch.actions.shape
        data = _Rows.of(batch, self.policy.device)
        now_rows = np.arange(steps * n_envs)
        actions_flat = data.tensor(batch.actions.reshape(-1).astype(np.int64))  # [T*E*N]
        behaviour = data.tensor(batch.log_prob.reshape(-1))  # [T*E*N]

        with torch.no_grad():
            next_q = greedy_next_q_tot(self.target, data, now_rows + n_envs, self._chooser).reshape(steps, n_envs)
            pre = _forward(self.policy, data, now_rows, actions_flat, self.config.critic_trains_encoder)
            q_tot_now = pre.q_tot.reshape(steps, n_envs)
            truncated = data.tensor(batch.truncated)
            terminated = data.tensor(batch.terminated)
            # After a truncation the next row already belongs to a new episode (auto-reset):
            # bootstrap from the online estimate of the truncated state itself instead.
            next_values = torch.where(truncated, q_tot_now, next_q)
            returns = self._returns(data.tensor(batch.reward), next_values, terminated, terminated | truncated)
            adv_gk = sequential_advantages(pre.q_taken, pre.values)
            prox_gk = action_log_prob(pre.logits, pre.actions)
            flat_size = steps * n_envs * n_agents
            advantages = _scatter_flat(adv_gk, pre, flat_size)  # [T*E*N]
            prox = _scatter_flat(prox_gk, pre, flat_size)  # [T*E*N]
            # Return-based advantage: GAE of the team reward against each agent's value head.
            v_now = _scatter_flat(pre.value, pre, flat_size).reshape(steps, n_envs, n_agents)
            v_last = _state_values(self.policy, data, now_rows[-n_envs:] + n_envs).reshape(1, n_envs, n_agents)
            team_reward = data.tensor(batch.reward)[..., None].expand(steps, n_envs, n_agents)
            gae_adv = gae(team_reward, torch.cat([v_now, v_last]), terminated, truncated, self.loss.gamma,
                          self.loss.gae_lambda)  # [T, E, N]
            value_targets = (gae_adv + v_now).reshape(-1)  # [T*E*N]
            gae_adv = gae_adv.reshape(-1)
            box_feats = data.box_features(data.tensor(now_rows))  # [T*E*N, 4]
        for group in self.optimizer.param_groups:
            group["lr"] = self.config.lr_at(self.updates)
        correct = self.config.stale_policy is StalePolicy.CORRECT
        rho = torch.exp(prox - behaviour).clamp(max=self.config.rho_bar) if correct else torch.ones_like(prox)
        old_log_prob = prox if correct else behaviour

        totals: dict[str, float] = {}
        count = 0
        for epoch in range(self.config.passes):
            train_actor = epoch < self.config.epochs and self.updates >= self.config.actor_warmup_updates
            order = self.rng.permutation(steps * n_envs)
            for rows in np.array_split(order, self.config.minibatches):
                rows = np.sort(rows)
                parts = self._minibatch_loss(
                    data, rows, n_agents, actions_flat, advantages, gae_adv, value_targets, old_log_prob, rho,
                    returns.reshape(-1), box_feats, train_actor,
                )
                self._optimise(parts["total"])
                for name, value in parts.items():
                    totals[name] = totals.get(name, 0.0) + float(value.detach())
                count += 1
        losses = {name: value / count for name, value in totals.items()}
        if self.replay is not None:
            self.replay.add(batch)
            replayed: dict[str, float] = {}
            for _ in range(self.config.replay_steps):
                for name, value in self._replay_step(self.config.replay_rows).items():
                    replayed[name] = replayed.get(name, 0.0) + float(value) / self.config.replay_steps
            losses.update({f"replay_{name}": value for name, value in replayed.items()})
        update_target(self.target, self.policy, self.config.target_update_rate)
        self.version += 1
        self.updates += 1
        if batch.scenario_starts or self.schedule_updates > 0 or not self.loss.entropy_decay_after_curriculum:
            self.schedule_updates += 1  # once started, the clock runs on whatever later batches hold
        losses["entropy_coef"] = self.loss.entropy_weight(self.schedule_updates)
        losses["lr"] = self.optimizer.param_groups[0]["lr"]
        losses["q_tot_mean"] = float(q_tot_now.mean())
        losses["return_target_mean"] = float(returns.mean())
        return UpdateStats(self.version, lag, False, time.perf_counter() - start, batch.agent_steps, losses)

    @property
    def _chooser(self) -> Policy | None:
        """The networks that pick the greedy next joint action of the targets (None: the target's own max)."""
        return self.policy if self.config.double_q else None

    def _replay_step(self, n_rows: int) -> dict[str, torch.Tensor]:
        """One critic-only step on replayed rows against one-step greedy targets of the target networks."""
        assert self.replay is not None
        sample = self.replay.sample(n_rows, self.config.replay_rewarded_fraction)
        batch, rows = sample.batch, sample.rows
        n_envs, n_agents = batch.n_envs, batch.actions.shape[2]
        data = _Rows.of(batch, self.policy.device)
        reward = data.tensor(batch.reward.reshape(-1)[rows])
        terminated = data.tensor(batch.terminated.reshape(-1)[rows])
        truncated_rows = batch.truncated.reshape(-1)[rows]
        with torch.no_grad():
            # After a truncation the next row is a new episode: bootstrap from the truncated state itself.
            following = greedy_next_q_tot(
                self.target, data, np.where(truncated_rows, rows, rows + n_envs), self._chooser
            )
            target = reward + self.loss.gamma * (~terminated).float() * following
        agents = data.tensor((rows[:, None] * n_agents + np.arange(n_agents)).reshape(-1))
        actions = data.tensor(batch.actions.reshape(-1).astype(np.int64))[agents]
        fwd = _forward(self.policy, data, rows, actions, self.config.critic_trains_encoder)
        parts = self._critic_losses(fwd, target)
        self._optimise(self._critic_total(parts))
        return {name: value.detach() for name, value in parts.items()}

    def _critic_losses(self, fwd: _Forward, target: torch.Tensor) -> dict[str, torch.Tensor]:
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

    def _minibatch_loss(
        self,
        data: _Rows,
        rows: np.ndarray,
        n_agents: int,
        actions_flat: torch.Tensor,
        advantages: torch.Tensor,
        gae_adv: torch.Tensor,
        value_targets: torch.Tensor,
        old_log_prob: torch.Tensor,
        rho: torch.Tensor,
        returns: torch.Tensor,
        box_feats: torch.Tensor,
        train_actor: bool = True,
    ) -> dict[str, torch.Tensor]:
        cfg = self.loss
        agents = data.tensor((rows[:, None] * n_agents + np.arange(n_agents)).reshape(-1))  # flat ids in batch
        fwd = _forward(self.policy, data, rows, actions_flat[agents], self.config.critic_trains_encoder)
        global_ids = agents[fwd.index]  # [G, K] ids into the whole batch
        mask = fwd.mask
        adv_critic, adv_gae = advantages[global_ids], gae_adv[global_ids]
        if cfg.normalise_advantages:
            adv_critic, adv_gae = normalise_advantages(adv_critic, mask), normalise_advantages(adv_gae, mask)
        adv = _actor_advantage(cfg, adv_critic, adv_gae, mask)
        log_prob = action_log_prob(fwd.logits, fwd.actions)
        weight = rho[global_ids]
        actor = ppo_clip_loss(log_prob, old_log_prob[global_ids], adv * weight, mask, cfg.clip_eps)
        entropy = entropy_bonus(fwd.logits, mask)
        critic = self._critic_losses(fwd, returns[data.tensor(rows)])
        value = value_loss(fwd.value, value_targets[global_ids], mask)
        pos = data.agent_pos[data.tensor(rows)].reshape(-1, 2)[fwd.index]  # [G, K, 2]
        aux_target = aux_state_targets(pos, box_feats[global_ids], mask)
        aux = aux_state_loss(fwd.aux, aux_target, mask)
        actor_on = float(train_actor)
        total = (
            actor_on * (actor - cfg.entropy_weight(self.schedule_updates) * entropy)
            + self._critic_total(critic)
            + cfg.value_coef * value
            + cfg.aux_coef * aux
        )
        kl = approx_kl(log_prob, old_log_prob[global_ids], mask)
        return {"total": total, "actor": actor, "entropy": entropy, "kl": kl, **critic, "value": value, "aux": aux}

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
        self.rng = _rng_from_state(state["rng"])  # type: ignore[arg-type]
        torch.set_rng_state(state["torch_rng"])  # type: ignore[arg-type]


def _actor_advantage(cfg: LossConfig, critic: torch.Tensor, returns: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The actor's advantage [G, K] from the critic's Q^m - V^m and the GAE one (both [G, K], mask [G, K])."""
    form = cfg.advantage
    if form is AdvantageForm.CRITIC:
        return critic
    if form is AdvantageForm.GAE:
        return returns
    if form is AdvantageForm.MIX:
        return cfg.advantage_mix * returns + (1.0 - cfg.advantage_mix) * critic
    last = torch.zeros_like(mask)  # SEQUENTIAL: the last valid position of each group decides last
    last.scatter_(1, (mask.long().sum(1, keepdim=True) - 1).clamp(min=0), True)
    return torch.where(last & mask, returns, critic)


def _scatter_flat(values_gk: torch.Tensor, fwd: _Forward, size: int) -> torch.Tensor:
    """Group layout [G, K] back to the flat agent layout [size] (the rows of ``fwd`` are 0..R-1)."""
    out = torch.zeros(size, dtype=values_gk.dtype, device=values_gk.device)
    out[fwd.index[fwd.mask]] = values_gk[fwd.mask]
    return out


def _rng_state(rng: np.random.Generator) -> dict[str, object]:
    # numpy's PCG64 state is a dict of ints: safe for weights_only loading (no pickled objects).
    state = rng.bit_generator.state
    return {"bit_generator": state["bit_generator"], "state": dict(state["state"]),
            "has_uint32": state["has_uint32"], "uinteger": state["uinteger"]}


def _rng_from_state(state: dict[str, object]) -> np.random.Generator:
    rng = np.random.default_rng()
    rng.bit_generator.state = state
    return rng
