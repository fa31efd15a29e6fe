"""QMIX (and VDN): per-agent Q-networks, a monotonic mixer, learned off-policy from a bounded replay.

The agent network is the Policy's critic over groups of one on the shared CNN + GAT encoder
(``learner.agent_nets``): Q(o_i, .) in R^A, one set of weights for every agent. Q_tot mixes the taken
actions' Q_i with the existing monotonic mixer (``learner.networks.mixer``: hypernetworks on the
entity-set global-state code, here also on each agent's encoding, weights >= 0) or, for VDN, their sum.

The data path differs from the on-policy learners': each trajectory batch goes into the learner's
replay (``learner.episode_replay``, bounded in transitions), and an update takes the gradient steps the batch
earns at ``replay_ratio`` (sampled transitions per received one, pymarl's 32) on ``batch_rows`` transitions
each, once the replay holds ``warmup_transitions``:

    y = r + gamma (1 - terminated) Q̄_tot(s', a'),   a'_i = argmax_a Q_i(o'_i, a) (online, double-Q)
                                                       or argmax of the target's Q_i (plain max)
    loss = mean over the sampled transitions of (y - Q_tot(s, a))^2

over the available actions only. A truncated transition's s' is the state its episode ended in
(``TrajectoryBatch.final``: the worker resets the copy, so the next row is a new episode's). The target
networks are a hard copy every ``target_update_episodes`` episodes run (pymarl's 200). Exploration: the weights it
publishes carry epsilon of a linear schedule in the env steps the learner has consumed
(``learner.q_acting``), so every rollout worker explores at the rate of the run, also after a resume.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from common.seeds import Stream, stream_seed
from learner.agent_nets import agent_q
from learner.baseline_config import QmixConfig
from learner.batch import TrajectoryBatch
from learner.episode_replay import EpisodeReplay, SegmentSample
from learner.losses import td_loss
from learner.networks.action_mask import mask_logits
from learner.networks.mixer import make_target, update_target
from learner.policy import Policy
from learner.learner_state import counters_state, load_counters
from learner.rows import StateRows as _Rows
from learner.update import UpdateStats
from learner.weights_io import policy_bytes

_COUNTERS = ("version", "updates", "grad_steps", "env_steps")

# ---------------------------------------------------------------- pure pieces


def epsilon_schedule(env_steps: int, start: float, finish: float, anneal_steps: int) -> float:
    """Linear anneal from ``start`` to ``finish`` over ``anneal_steps`` env steps, then ``finish``."""
    if anneal_steps <= 0:
        return finish
    frac = min(1.0, max(0, env_steps) / anneal_steps)
    return start + frac * (finish - start)


def next_agent_values(
    q_target_next: torch.Tensor, q_online_next: torch.Tensor | None, allowed_next: torch.Tensor | None
) -> torch.Tensor:
    """Q̄_i(o'_i, a'_i) [B] from the target's Q [B, A]: a' is the argmax of the online Q [B, A] (double-Q)
    or, without it (None), of the target's own Q; both over the available actions ``allowed_next`` [B, A]."""
    chooser = q_target_next if q_online_next is None else q_online_next
    pick = mask_logits(chooser, allowed_next).argmax(dim=-1)  # [B]
    return q_target_next.gather(-1, pick[:, None])[:, 0]


def gradient_steps_earned(credit: float, env_steps: int, replay_ratio: float, batch_rows: int) -> tuple[int, float]:
    """(steps to take now, credit left): a batch of ``env_steps`` transitions earns ``replay_ratio * env_steps /
    batch_rows`` gradient steps of ``batch_rows`` transitions; the fraction carries to the next batch."""
    credit += replay_ratio * env_steps / batch_rows
    steps = int(credit + 1e-9)
    return steps, credit - steps


def q_targets(reward: torch.Tensor, terminated: torch.Tensor, next_q_tot: torch.Tensor, gamma: float) -> torch.Tensor:
    """One-step targets y = r + gamma (1 - terminated) Q̄_tot(s') [R], detached."""
    return (reward.float() + gamma * (~terminated.bool()).float() * next_q_tot.float()).detach()


# ---------------------------------------------------------------- the learner


class QmixLearner:
    """Owns the agent Q-networks and mixer (inside ``policy``), their target copy, RMSprop and the replay."""

    def __init__(self, policy: Policy, config: QmixConfig, seed: int = 0) -> None:
        self.policy = policy
        self.config = config
        self.target = make_target(policy)
        params = [*policy.obs_encoder.parameters(), *policy.group_encoder.parameters(), *policy.critic.parameters(),
                  *policy.token_parameters()]  # model.recurrent, model.agent_ids
        if not config.vdn:
            params += [*policy.mixer.parameters(), *policy.state_encoder.parameters()]
        self.optimizer = torch.optim.RMSprop(params, lr=config.lr, alpha=config.rms_alpha, eps=config.rms_eps)
        self.replay = EpisodeReplay(config.replay_transitions, stream_seed(seed, Stream.EPISODE_REPLAY))
        self.version = 0
        self.updates = 0
        self.grad_steps = 0
        self.env_steps = 0
        self.episodes = 0  # episode ends in the batches received (all copies), pymarl's episode count
        self.step_credit = 0.0  # gradient steps earned by the replay ratio and not yet taken
        self.target_episodes = 0  # self.episodes at the last target update
        self.rng = np.random.default_rng(seed)
        self._set_epsilon()

    @property
    def epsilon(self) -> float:
        cfg = self.config
        return epsilon_schedule(self.env_steps, cfg.epsilon_start, cfg.epsilon_finish, cfg.epsilon_anneal_steps)

    def _set_epsilon(self) -> None:
        self.policy.q_epsilon = self.epsilon  # published with the weights (learner.q_acting)

    def _mix(self, net: Policy, q_agents: torch.Tensor, encoded: torch.Tensor, data: _Rows, rows: np.ndarray
             ) -> torch.Tensor:
        """Q_tot [R] of state ``rows`` from the agents' Q [R * N] and encodings [R * N, 1, d]."""
        n_agents = data.grid.shape[1]
        if self.config.vdn:
            return q_agents.reshape(len(rows), n_agents).sum(1)
        group_env = torch.arange(q_agents.shape[0], device=q_agents.device) // n_agents  # [R * N]: each agent's row
        mask = torch.ones(q_agents.shape[0], 1, dtype=torch.bool, device=q_agents.device)
        return net.mix(q_agents, encoded, mask, group_env, data.entities(data.tensor(rows)))

    def _segment_loss_terms(self, sample: SegmentSample) -> tuple[torch.Tensor, torch.Tensor]:
        """Q_tot [R] and targets y [R] of one segment's sampled rows."""
        batch, rows = sample.batch, sample.rows
        data = _Rows.of(batch, self.policy.device)
        rows_t = data.tensor(rows)
        grid, box_mask = data.grid[rows_t].flatten(0, 1), data.box_mask[rows_t].flatten(0, 1)
        n_agents = batch.n_agents
        agents = data.tensor((rows[:, None] * n_agents + np.arange(n_agents)).reshape(-1))
        actions = data.tensor(batch.actions.reshape(-1).astype(np.int64))[agents]  # [R * N]
        memory = data.recurrent[rows_t].flatten(0, 1)  # the stored states (model.recurrent)
        index = agents % n_agents  # each agent's index in its copy (model.agent_ids)
        q, encoded, _, _ = agent_q(self.policy, grid, box_mask, memory, index)
        q_tot = self._mix(self.policy, q.gather(-1, actions[:, None])[:, 0], encoded, data, rows)
        with torch.no_grad():
            next_rows = batch.next_rows()[rows]  # row t + 1 of the same copy, or the final state of a truncation
            next_t = data.tensor(next_rows)
            n_grid, n_box = data.grid[next_t].flatten(0, 1), data.box_mask[next_t].flatten(0, 1)
            memory_next = data.recurrent[next_t].flatten(0, 1)
            q_next_target, encoded_next, allowed_next, _ = agent_q(self.target, n_grid, n_box, memory_next, index)
            q_next_online = (agent_q(self.policy, n_grid, n_box, memory_next, index)[0] if self.config.double_q
                             else None)
            next_values = next_agent_values(q_next_target, q_next_online, allowed_next)
            next_q_tot = self._mix(self.target, next_values, encoded_next, data, next_rows)
            reward = data.tensor(batch.reward.reshape(-1)[rows])
            terminated = data.tensor(batch.terminated.reshape(-1)[rows])
            target = q_targets(reward, terminated, next_q_tot, self.config.gamma)
        return q_tot, target

    def _gradient_step(self) -> dict[str, float]:
        cfg = self.config
        terms = [self._segment_loss_terms(s) for s in self.replay.sample(cfg.batch_rows, cfg.segments_per_step)]
        q_tot, target = (torch.cat(parts) for parts in zip(*terms, strict=True))
        loss = td_loss(q_tot, target)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.optimizer.param_groups[0]["params"], cfg.max_grad_norm)
        self.optimizer.step()
        self.grad_steps += 1
        return {"td": float(loss.detach()), "q_tot_mean": float(q_tot.detach().mean()),
                "return_target_mean": float(target.mean())}

    def update(self, batch: TrajectoryBatch) -> UpdateStats:
        """Store the batch, take the replay's gradient steps, advance epsilon; stale batches are never dropped
        (Q-learning targets hold for transitions of any behaviour policy)."""
        start = time.perf_counter()
        lag = self.version - batch.policy_version
        self.replay.add(batch)
        self.env_steps += batch.env_steps
        self.episodes += int(np.count_nonzero(batch.terminated | batch.truncated))
        totals: dict[str, float] = {}
        steps = 0
        if self.replay.transitions >= self.config.warmup_transitions:
            steps, self.step_credit = gradient_steps_earned(
                self.step_credit, batch.env_steps, self.config.replay_ratio, self.config.batch_rows)
        for _ in range(steps):
            for name, value in self._gradient_step().items():
                totals[name] = totals.get(name, 0.0) + value / steps
        if self.episodes - self.target_episodes >= self.config.target_update_episodes:
            update_target(self.target, self.policy, 1.0)
            self.target_episodes = self.episodes
        self.version += 1
        self.updates += 1
        self._set_epsilon()
        losses = {**totals, "epsilon": self.epsilon, "replay_transitions": float(self.replay.transitions)}
        return UpdateStats(self.version, lag, False, time.perf_counter() - start, batch.agent_steps, losses)

    # ------------------------------------------------------------------ weights and state

    def weights(self) -> bytes:
        """The acting weights, tagged with the current version and epsilon (``acting`` metadata)."""
        return policy_bytes(self.policy, self.version)

    def state_dict(self) -> dict[str, object]:
        """Everything a resumed learner needs but the replay (refilled after a resume, as pymarl's is)."""
        return {
            "algorithm": "vdn" if self.config.vdn else "qmix",
            "policy": self.policy.state_dict(),
            "target": self.target.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            **counters_state(self, _COUNTERS),
            "schedule": {"episodes": self.episodes, "target_episodes": self.target_episodes,
                         "step_credit": self.step_credit},
        }

    def load_state_dict(self, state: dict[str, object]) -> None:
        self.policy.load_state_dict(state["policy"])  # type: ignore[arg-type]
        self.target.load_state_dict(state["target"])  # type: ignore[arg-type]
        self.optimizer.load_state_dict(state["optimizer"])  # type: ignore[arg-type]
        load_counters(self, state, _COUNTERS)
        schedule = state.get("schedule", {})  # absent from checkpoints written before the replay ratio
        self.episodes = int(schedule.get("episodes", 0))  # type: ignore[union-attr]
        self.target_episodes = int(schedule.get("target_episodes", 0))  # type: ignore[union-attr]
        self.step_credit = float(schedule.get("step_credit", 0.0))  # type: ignore[union-attr]
        self._set_epsilon()
