"""MAPPO (and IPPO): shared-parameter PPO with a value critic, learning from one trajectory batch at a time.

The actor is the Policy's actor over groups of one (``learner.agent_nets``): pi(a_i | o_i) with the
shared CNN + GAT observation encoder, one set of weights for every agent. The critic is a separate
network, as in the reference implementation (marlbenchmark/on-policy), with its own optimiser:

* MAPPO: V(s) of the global state, the existing entity-set state encoder + an MLP, one value per copy
  and step, the same for every agent of the copy (the team reward is shared);
* IPPO: V(o_i) of each agent's own observation, a second CNN + GAT encoder + an MLP.

An update: value predictions at every state row (T + 1 of them), denormalised when value normalisation
is on; GAE of the team reward (``learner.advantages.gae``) and the returns A + V; the value normaliser
absorbs the returns; advantages normalised over the batch; then ``ppo_epochs`` passes of
``minibatches`` minibatches of state rows, each one step of PPO-clip - entropy (actor optimiser) and the
clipped Huber value loss on normalised returns (critic optimiser). Pure maths, no Ray inside.
"""

from __future__ import annotations

import time

import numpy as np
import torch
from torch import nn

from learner.advantages import gae
from learner.baseline_config import MappoConfig
from learner.batch import TrajectoryBatch
from learner.agent_nets import actor_logits
from learner.losses import entropy_bonus, ppo_clip_loss
from learner.networks.actor import action_log_prob
from learner.networks.obs_encoder import ObsEncoder
from learner.networks.state_encoder import GlobalStateEncoder
from learner.policy import Policy
from learner.state_features import EntitySets
from learner.learner_state import counters_state, load_counters
from learner.rows import StateRows as _Rows
from learner.sequences import minibatch_rows
from learner.update import UpdateStats
from learner.weights_io import policy_bytes


# ---------------------------------------------------------------- pure pieces


def huber(error: torch.Tensor, delta: float) -> torch.Tensor:
    """Elementwise Huber loss: e^2 / 2 where |e| <= delta, else delta (|e| - delta / 2)."""
    absolute = error.abs()
    return torch.where(absolute <= delta, 0.5 * error**2, delta * (absolute - 0.5 * delta))


def clipped_value_loss(
    values: torch.Tensor,
    old_values: torch.Tensor,
    targets: torch.Tensor,
    clip_eps: float,
    huber_delta: float,
    clipped: bool = True,
) -> torch.Tensor:
    """MAPPO's value loss, mean over entries: max(huber(G - V), huber(G - V_clip)) with
    V_clip = V_old + clip(V - V_old, -eps, eps) (only the first term when ``clipped`` is False).
    values, old_values, targets: same shape, in the normalised space when value normalisation is on."""
    targets = targets.detach()
    original = huber(targets - values, huber_delta)
    if not clipped:
        return original.mean()
    v_clip = old_values.detach() + (values - old_values.detach()).clamp(-clip_eps, clip_eps)
    return torch.maximum(original, huber(targets - v_clip, huber_delta)).mean()


def batch_normalise(x: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    """(x - mean) / (std + eps) over every entry (the reference normalises advantages over the whole batch)."""
    return (x - x.mean()) / (x.std(unbiased=False) + eps)


class ValueNorm:
    """Running debiased mean and variance of the value targets (an exponential moving average with decay
    ``beta``, debiased as Adam's moments are); values are learned in the normalised space."""

    def __init__(self, beta: float = 0.99999, eps: float = 1e-5) -> None:
        self.beta, self.eps = beta, eps
        self.mean = torch.zeros((), dtype=torch.float64)
        self.mean_sq = torch.zeros((), dtype=torch.float64)
        self.debias = torch.zeros((), dtype=torch.float64)

    def update(self, x: torch.Tensor) -> None:
        """Absorb one batch of targets (any shape)."""
        x = x.detach().double()
        b = self.beta
        self.mean = b * self.mean + (1 - b) * x.mean()
        self.mean_sq = b * self.mean_sq + (1 - b) * (x**2).mean()
        self.debias = b * self.debias + (1 - b)

    def stats(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Debiased (mean, variance); the variance is floored at 1e-2."""
        scale = self.debias.clamp(min=self.eps)
        mean = self.mean / scale
        return mean, (self.mean_sq / scale - mean**2).clamp(min=1e-2)

    def normalise(self, x: torch.Tensor) -> torch.Tensor:
        mean, var = self.stats()
        return ((x.double() - mean) / var.sqrt()).to(x.dtype)

    def denormalise(self, x: torch.Tensor) -> torch.Tensor:
        mean, var = self.stats()
        return (x.double() * var.sqrt() + mean).to(x.dtype)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {"mean": self.mean, "mean_sq": self.mean_sq, "debias": self.debias}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self.mean, self.mean_sq, self.debias = (state[k].double() for k in ("mean", "mean_sq", "debias"))


# ---------------------------------------------------------------- critics


def _head(width: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(width, width), nn.ReLU(), nn.Linear(width, 1))


class CentralValue(nn.Module):
    """MAPPO's critic: entity sets of the global state (any N, M) -> V(s) [B]."""

    def __init__(self, policy: Policy) -> None:
        super().__init__()
        self.encoder = GlobalStateEncoder(policy.model_config)
        self.head = _head(policy.model_config.state_dim)

    def forward(self, entities: EntitySets) -> torch.Tensor:
        return self.head(self.encoder(entities))[:, 0]


class LocalValue(nn.Module):
    """IPPO's critic: each agent's own observation (a CNN + GAT encoder of its own) -> V(o_i) [B]."""

    def __init__(self, policy: Policy) -> None:
        super().__init__()
        self.encoder = ObsEncoder(policy.model_config)
        self.head = _head(policy.model_config.embed_dim)

    def forward(self, grid: torch.Tensor, box_mask: torch.Tensor) -> torch.Tensor:
        return self.head(self.encoder(grid, box_mask))[:, 0]


# ---------------------------------------------------------------- the learner


class MappoLearner:
    """Owns the shared actor (inside ``policy``), the value network and two Adam optimisers."""

    def __init__(self, policy: Policy, config: MappoConfig, seed: int = 0, centralised: bool = True) -> None:
        self.policy = policy
        self.config = config
        self.centralised = centralised
        device = policy.device
        self.value_net: nn.Module = (CentralValue(policy) if centralised else LocalValue(policy)).to(device)
        actor_params = [*policy.obs_encoder.parameters(), *policy.group_encoder.parameters(),
                        *policy.actor.parameters(), *policy.token_parameters()]
        self.actor_optimizer = torch.optim.Adam(actor_params, lr=config.lr, eps=config.adam_eps)
        self.critic_optimizer = torch.optim.Adam(self.value_net.parameters(), lr=config.critic_lr, eps=config.adam_eps)
        self.value_norm = ValueNorm(config.value_norm_beta)
        self.version = 0
        self.updates = 0
        self.rng = np.random.default_rng(seed)

    def _values(self, data: _Rows, rows: np.ndarray) -> torch.Tensor:
        """V [len(rows)] (MAPPO) or [len(rows) * N] (IPPO) of state ``rows``, in the normalised space."""
        rows_t = data.tensor(rows)
        if self.centralised:
            return self.value_net(data.entities(rows_t))
        return self.value_net(data.grid[rows_t].flatten(0, 1), data.box_mask[rows_t].flatten(0, 1))

    def update(self, batch: TrajectoryBatch) -> UpdateStats:
        start = time.perf_counter()
        cfg = self.config
        lag = self.version - batch.policy_version
        if lag > cfg.max_policy_lag:
            return UpdateStats(self.version, lag, True, time.perf_counter() - start, batch.agent_steps)
        steps, n_envs, n_agents = batch.actions.shape
        data = _Rows.of(batch, self.policy.device)
        value_shape = (steps + 1, n_envs) if self.centralised else (steps + 1, n_envs, n_agents)
        with torch.no_grad():
            cut = np.flatnonzero(batch.truncated.reshape(-1))  # transitions bootstrapped from a final state
            n_rows = (steps + 1) * n_envs
            raw = self._values(data, np.concatenate([np.arange(n_rows), batch.next_rows()[cut]]))  # normalised
            raw = raw.reshape(n_rows + len(cut), -1)  # [rows, 1] (MAPPO) or [rows, N] (IPPO)
            every = self.value_norm.denormalise(raw) if cfg.value_norm else raw
            predicted = raw[:n_rows].reshape(value_shape)
            values = every[:n_rows].reshape(value_shape)
            final_values = torch.zeros_like(values[:-1]).reshape(steps * n_envs, *value_shape[2:])
            final_values[data.tensor(cut)] = every[n_rows:].reshape(len(cut), *value_shape[2:])
            reward = data.tensor(batch.reward)  # [T, E]
            if not self.centralised:
                reward = reward[..., None].expand(steps, n_envs, n_agents)
            advantages = gae(reward, values, data.tensor(batch.terminated), data.tensor(batch.truncated),
                             cfg.gamma, cfg.gae_lambda, final_values.reshape(values[:-1].shape))  # [T, E(, N)]
            returns = advantages + values[:-1]
            if cfg.value_norm:
                self.value_norm.update(returns)
                targets = self.value_norm.normalise(returns)
            else:
                targets = returns
            old_values = predicted[:-1]
            per_agent = advantages if not self.centralised else advantages[..., None].expand(steps, n_envs, n_agents)
            per_agent = per_agent.reshape(-1)  # [T*E*N]
            if cfg.normalise_advantages:
                per_agent = batch_normalise(per_agent)
        actions = data.tensor(batch.actions.reshape(-1).astype(np.int64))  # [T*E*N]
        behaviour = data.tensor(batch.log_prob.reshape(-1))  # [T*E*N]
        targets, old_values = targets.reshape(-1), old_values.reshape(-1)  # [T*E] or [T*E*N]

        totals: dict[str, float] = {}
        count = 0
        for _ in range(cfg.ppo_epochs):
            for rows in minibatch_rows(self.rng, steps, n_envs, self.config.minibatches, self.config.chunk_length):
                agents = data.tensor((rows[:, None] * n_agents + np.arange(n_agents)).reshape(-1))
                value_ids = data.tensor(rows) if self.centralised else agents
                parts = self._minibatch(data, rows, agents, actions, behaviour, per_agent,
                                        targets[value_ids], old_values[value_ids])
                for name, value in parts.items():
                    totals[name] = totals.get(name, 0.0) + float(value)
                count += 1
        self.version += 1
        self.updates += 1
        losses = {name: value / count for name, value in totals.items()}
        losses["value_mean"] = float(values.mean())
        losses["return_target_mean"] = float(returns.mean())
        return UpdateStats(self.version, lag, False, time.perf_counter() - start, batch.agent_steps, losses)

    def _minibatch(
        self, data: _Rows, rows: np.ndarray, agents: torch.Tensor, actions: torch.Tensor, behaviour: torch.Tensor,
        advantages: torch.Tensor, targets: torch.Tensor, old_values: torch.Tensor,
    ) -> dict[str, torch.Tensor]:
        cfg = self.config
        rows_t = data.tensor(rows)
        logits = actor_logits(self.policy, data.grid[rows_t].flatten(0, 1), data.box_mask[rows_t].flatten(0, 1),
                              data.recurrent[rows_t].flatten(0, 1),  # MAPPO's recurrent actor: from the stored state
                              agents % data.n_agents,  # the agents' indices (model.agent_ids)
                              data.episode_start[rows_t].repeat_interleave(data.n_agents), cfg.chunk_length)
        mask = torch.ones(logits.shape[0], dtype=torch.bool, device=logits.device)
        log_prob = action_log_prob(logits, actions[agents])
        actor = ppo_clip_loss(log_prob, behaviour[agents], advantages[agents], mask, cfg.clip_eps)
        entropy = entropy_bonus(logits, mask)
        value = clipped_value_loss(self._values(data, rows), old_values, targets, cfg.clip_eps, cfg.huber_delta,
                                   cfg.clipped_value_loss)
        self.actor_optimizer.zero_grad(set_to_none=True)
        self.critic_optimizer.zero_grad(set_to_none=True)
        (actor - cfg.entropy_coef * entropy + cfg.value_coef * value).backward()
        for optimizer in (self.actor_optimizer, self.critic_optimizer):
            torch.nn.utils.clip_grad_norm_(optimizer.param_groups[0]["params"], cfg.max_grad_norm)
            optimizer.step()
        return {"actor": actor.detach(), "entropy": entropy.detach(), "value": value.detach()}

    # ------------------------------------------------------------------ weights and state

    def weights(self) -> bytes:
        """The acting weights (the Policy: encoder and actor), tagged with the current version."""
        return policy_bytes(self.policy, self.version)

    def state_dict(self) -> dict[str, object]:
        """Everything a resumed learner needs; loadable with ``torch.load(weights_only=True)``."""
        return {
            "algorithm": "mappo" if self.centralised else "ippo",
            "policy": self.policy.state_dict(),
            "value_net": self.value_net.state_dict(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
            "value_norm": self.value_norm.state_dict(),
            **counters_state(self),
        }

    def load_state_dict(self, state: dict[str, object]) -> None:
        self.policy.load_state_dict(state["policy"])  # type: ignore[arg-type]
        self.value_net.load_state_dict(state["value_net"])  # type: ignore[arg-type]
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])  # type: ignore[arg-type]
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])  # type: ignore[arg-type]
        self.value_norm.load_state_dict(state["value_norm"])  # type: ignore[arg-type]
        load_counters(self, state)
