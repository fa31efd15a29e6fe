"""The SOS-MARL policy: one object that owns every network and turns observations into a joint decision.

Rollout workers, evaluation and the policy server all call :meth:`Policy.act`
on a batch of E environment copies x N agents: encode each observation,
score (sigma with the affect GRU, w for neighbour pairs), group, encode
every group, decode every group's actions autoregressively and, if asked,
read the group critic's values. The learner calls :meth:`Policy.evaluate`
(teacher-forced) and :meth:`Policy.mix`.

The weights' bytes and files (safetensors with the configs in the metadata)
are ``learner/weights_io.py``'s.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from torch import nn

from learner.config import ConfigError, GroupingConfig, GroupingMode, ModelConfig
from learner.grouping import (GroupAssignment, build_group_index, group_agents, group_ages, kept_scores,
                              neighbour_pairs, random_scores, randomised_scores)
from learner.networks.action_mask import wall_moves_allowed
from learner.networks.actor import SequentialActor
from learner.networks.critic import GroupCritic, expected_q, taken_q
from learner.networks.group_encoder import GroupEncoder
from learner.networks.memory import CodeStack, LastActionInput, RecurrentMemory
from learner.networks.mixer import GroupMixer, group_states
from learner.networks.obs_encoder import ObsEncoder
from learner.networks.scoring import AffectScorer, RelatedScorer
from learner.networks.state_encoder import GlobalStateEncoder
from learner.observations import AgentObservations, agent_indices, check_act_inputs, prepare_observations
from learner.policy_types import GroupEvaluation, PolicyOutput
from learner.precision import float32
from learner.sequences import scan_tokens
from learner.state_features import EntitySets


def _as_tensor(x: np.ndarray | torch.Tensor, device: torch.device) -> torch.Tensor:
    return torch.as_tensor(x, device=device)


class Policy(nn.Module):
    """Every SOS-MARL network plus the grouping procedure; see the module docstring."""

    def __init__(
        self,
        model: ModelConfig | None = None,
        grouping: GroupingConfig | None = None,
        seed: int = 0,
    ) -> None:
        super().__init__()
        self.model_config = model or ModelConfig()
        self.grouping_config = grouping or GroupingConfig()
        cfg = self.model_config
        # The initial weights are a function of ``seed`` alone, never of what drew from torch's global generator
        # before: the in-process runner builds its rollout workers' policies before the learner's, the learner
        # actor builds the learner's first, and the same seed must give both the same networks.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.obs_encoder = ObsEncoder(cfg)
            self.group_encoder = GroupEncoder(cfg)
            self.actor = SequentialActor(cfg)
            self.critic = GroupCritic(cfg)
            # V(o_g) per agent from its group encoding: the baseline of the return-based (GAE) advantage.
            self.value_head = nn.Sequential(nn.Linear(cfg.embed_dim, cfg.embed_dim), nn.ReLU(),
                                            nn.Linear(cfg.embed_dim, 1))
            self.state_encoder = GlobalStateEncoder(cfg)
            self.mixer = GroupMixer(cfg)
            self.affect = AffectScorer(cfg)
            self.related = RelatedScorer(cfg)
            # Last, so that a model without it draws every other weight as before.
            self.recurrent: RecurrentMemory | CodeStack | None = (
                RecurrentMemory(cfg) if cfg.recurrent else CodeStack(cfg) if cfg.frame_stack > 1 else None)
            self.agent_embed = nn.Embedding(cfg.agent_ids, cfg.embed_dim) if cfg.agent_ids else None
            if self.agent_embed is not None:
                nn.init.zeros_(self.agent_embed.weight)  # start as the id-free policy (the gradient is not zero)
            self.last_action = LastActionInput(cfg) if cfg.last_action else None
        self._seed = seed
        self._rng = np.random.default_rng(seed)
        self._generators: dict[torch.device, torch.Generator] = {}
        # Compiled forwards used by ``act`` only; a plain dict so that they register no submodules.
        self._inference_forwards: dict[str, Callable[..., torch.Tensor]] = {}
        # Set by weights whose ``acting`` metadata says so (QMIX / VDN; ``learner.weights_io.load_weights``): act
        # epsilon-greedily on the per-agent Q of the critic instead of sampling the actor (learner.q_acting);
        # None: the actor acts.
        self.q_epsilon: float | None = None
        self._acting_grouping = self.grouping_config

    @property
    def acting_tau(self) -> float | None:
        """The edge threshold the learned grouping acts with when it is not ``grouping.tau``: set from the held-out
        labels by the trainer (``learner.tau_from_heldout``) and carried with the weights; None: ``grouping.tau``."""
        tau = self._acting_grouping.tau
        return None if self._acting_grouping is self.grouping_config else tau

    @acting_tau.setter
    def acting_tau(self, tau: float | None) -> None:
        if tau is None:
            self._acting_grouping = self.grouping_config
        elif not 0.0 <= float(tau) <= 1.0:
            raise ConfigError(f"the acting tau must be in [0, 1], got {tau}")
        else:
            self._acting_grouping = self.grouping_config.replace(tau=float(tau))

    @property
    def device(self) -> torch.device:
        return self.obs_encoder.env_cnn.proj.weight.device

    def compile_inference(self) -> None:
        """Use a ``torch.compile``'d observation encoder in :meth:`act` (inference only).

        Measured with benchmarks/bench_model.py --compile: the encoder of 1000 agents runs
        1.4x faster compiled, for a one-off compile per batch shape; the training step does
        not gain (docs/MODEL.md), so :meth:`evaluate` stays eager. Worth it for a long-lived
        rollout worker or policy server with a fixed batch shape.
        """
        self._inference_forwards["obs_encoder"] = torch.compile(self.obs_encoder, dynamic=False)

    def __getstate__(self) -> dict:
        # Copies (target networks) and pickles leave compiled forwards behind: they belong to one process.
        state = self.__dict__.copy()
        state["_inference_forwards"] = {}
        return state

    def _generator(self, device: torch.device) -> torch.Generator:
        # Action sampling draws from a seeded generator on the policy's device (one per device).
        if device not in self._generators:
            self._generators[device] = torch.Generator(device=device).manual_seed(self._seed)
        return self._generators[device]

    @property
    def recurrent_size(self) -> int:
        """Dr: width of the recurrent state, the memory's GRU state (``ModelConfig.recurrent``) then the previous
        action's one-hot (``ModelConfig.last_action``); 0 without either."""
        return self.memory_size + (0 if self.last_action is None else self.last_action.width)

    @property
    def memory_size(self) -> int:
        """Dg: the memory's part of the recurrent state (its first columns; 0 without ``model.recurrent`` or ``model.frame_stack``)."""
        return 0 if self.recurrent is None else self.recurrent.hidden_size

    @property
    def _group_size(self) -> int:
        """Dk: the previous step's group of each agent (1 column with ``grouping.keep_margin`` or
        ``grouping.min_group_lifetime`` in auto mode) and its steps in a group (1 more with the lifetime)."""
        cfg = self.grouping_config
        if cfg.mode is not GroupingMode.AUTO:
            return 0
        return int(cfg.keep_margin > 0 or cfg.min_group_lifetime > 0) + int(cfg.min_group_lifetime > 0)

    @property
    def hidden_size(self) -> int:
        """H: width of the hidden array the caller carries: the affect GRU's state [Hs], the previous group [Dk],
        the recurrent state [Dr]."""
        return self.affect.hidden_size + self._group_size + self.recurrent_size

    def initial_hidden(self, n_envs: int, n_agents: int) -> np.ndarray:
        """Zero hidden state float32 [E, N, H] (a fresh episode)."""
        return np.zeros((n_envs, n_agents, self.hidden_size), np.float32)

    def split_hidden(self, hidden: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """hidden [..., H] -> the affect GRU's state [..., Hs] and the recurrent state [..., Dr] (views)."""
        hs = self.affect.hidden_size
        return hidden[..., :hs], hidden[..., hs + self._group_size:]

    def _hidden_tensors(self, hidden: np.ndarray, batch: int) -> tuple[torch.Tensor, torch.Tensor]:
        """hidden float32 [E, N, H] -> the affect GRU's state [B, Hs] and the recurrent state [B, Dr], on the device."""
        return tuple(_as_tensor(np.ascontiguousarray(h, np.float32), self.device).reshape(batch, -1)
                     for h in self.split_hidden(np.asarray(hidden)))  # type: ignore[return-value]

    def tokens(
        self, codes: torch.Tensor, recurrent: torch.Tensor, agent: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """codes f_t [B, d], recurrent state h_{t-1} [B, Dr], each agent's index in its copy int64 [B] -> the
        group encoder's tokens [B, d] and h_t [B, Dr]. With ``ModelConfig.agent_ids`` f_t gains the index's
        embedding first, with ``ModelConfig.last_action`` the previous action's (read off the state's last A
        columns); with ``ModelConfig.recurrent`` the token is f_t + g h_t, h_t = GRU(f_t, h_{t-1})
        (``learner.networks.memory``). h_t's action columns are h_{t-1}'s until :meth:`remember_actions` writes
        the decided actions there."""
        if self.agent_embed is not None:
            if agent is None:
                raise ValueError("model.agent_ids needs each agent's index")
            codes = codes + self.agent_embed(agent)
        memory, previous = recurrent[:, :self.memory_size], recurrent[:, self.memory_size:]  # [B, Dg], [B, A]
        if self.last_action is not None:
            codes = codes + self.last_action(previous).to(codes.dtype)
        if self.recurrent is None:
            return codes, recurrent
        tokens, memory = self.recurrent(codes, memory)
        return tokens, torch.cat([memory, previous.to(memory.dtype)], dim=-1)

    def remember_actions(self, hidden: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """hidden [B, H] after a decision, the actions decided int64 [B] -> hidden with their one-hot in the
        previous-action columns (``ModelConfig.last_action``; unchanged without it)."""
        return hidden if self.last_action is None else self.last_action.remember(hidden, actions)

    def token_parameters(self) -> list[nn.Parameter]:
        """The weights of :meth:`tokens` (the recurrent GRU, the agent-index and previous-action embeddings; none
        by default)."""
        return [p for m in (self.recurrent, self.agent_embed, self.last_action) if m is not None
                for p in m.parameters()]

    def observation_codes(self, obs: AgentObservations) -> torch.Tensor:
        """The group encoder's tokens [B, d] of prepared observations (from their stored recurrent state, or with
        ``obs.sequence`` the memory run along their steps: ``learner.sequences``)."""
        codes = self.obs_encoder.encode(obs.patches, obs.box_mask)  # [B, d]
        if obs.sequence:
            return scan_tokens(self.tokens, self.memory_size, obs.sequence, codes, obs.recurrent, obs.agent,
                               obs.starts)[0]  # type: ignore[arg-type]  # set with sequence
        return self.tokens(codes, obs.recurrent, obs.agent)[0]

    def _score(
        self, codes: torch.Tensor, hidden: torch.Tensor, agent_pos: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, torch.Tensor]:
        # codes [B, d], hidden [B, H], agent_pos [E, N, 2] -> sigma [E, N], pairs [P, 2], w [P], hidden [B, H].
        n_envs, n_agents = agent_pos.shape[:2]
        sigma, new_hidden = self.affect.step(codes, hidden)
        mode = self.grouping_config.mode
        pairs = w = None
        sigma_np = sigma.float().cpu().numpy().reshape(n_envs, n_agents)
        if mode in (GroupingMode.AUTO, GroupingMode.RANDOM, GroupingMode.DISTANCE):
            pairs = neighbour_pairs(agent_pos, self.grouping_config.neighbour_distance)
            if mode is GroupingMode.RANDOM:
                sigma_np, w = random_scores(self._rng, n_envs, n_agents, pairs.shape[0])
            elif mode is GroupingMode.DISTANCE:
                w = np.ones(pairs.shape[0], np.float32)  # every neighbour pair is an edge
            else:
                features = self.related.agent_features(codes, new_hidden)
                positions = _as_tensor(agent_pos.reshape(-1, 2), self.device)
                pair_t = _as_tensor(pairs, self.device)
                w = self.related(features, positions, pair_t, self.grouping_config.neighbour_distance)
                w = w.float().cpu().numpy()
        return sigma_np, pairs, w, new_hidden

    @torch.inference_mode()
    def act(
        self,
        grid: np.ndarray | torch.Tensor,
        box_mask: np.ndarray | torch.Tensor,
        agent_pos: np.ndarray,
        hidden: np.ndarray | None = None,
        *,
        greedy: bool = False,
        with_values: bool = True,
        random_copies: np.ndarray | None = None,
    ) -> PolicyOutput:
        """One joint decision.

        grid uint8 [E, N, C, 11, 11] (or flat [E*N, C, 11, 11]), box_mask bool
        [E, N, x] (or [E*N, x]), agent_pos int [E, N, 2], hidden float32
        [E, N, H] (None: zeros, a fresh episode); ``random_copies`` bool [E]: in auto mode the copies that group
        at random (training only: ``grouping.train_random_share``).
        """
        device = self.device
        grid_t = _as_tensor(grid, device)
        mask_t = _as_tensor(box_mask, device)
        agent_pos = np.asarray(agent_pos)
        n_envs, n_agents = check_act_inputs(self.model_config, grid_t, mask_t, agent_pos)
        batch = n_envs * n_agents
        if hidden is None:
            hidden = self.initial_hidden(n_envs, n_agents)
        if hidden.shape != (n_envs, n_agents, self.hidden_size):
            raise ConfigError(f"hidden must have shape {(n_envs, n_agents, self.hidden_size)}, got {hidden.shape}")
        if self.q_epsilon is not None:
            return self._act_on_q(grid_t.reshape(batch, *grid_t.shape[-3:]), mask_t.reshape(batch, -1),
                                  n_envs, n_agents, hidden, greedy)
        codes, groups, new_hidden = self._encode_and_group(grid_t, mask_t, agent_pos, hidden, random_copies)
        gi = build_group_index(groups)
        index = _as_tensor(gi.index, device)  # [G, K]
        member = _as_tensor(gi.mask, device)  # [G, K]
        memory = self.group_encoder(codes[index], member)  # [G, K, d]
        allowed = self.available_actions(grid_t.reshape(batch, *grid_t.shape[-3:]), index)
        masks_collisions = self.model_config.mask_collisions or (greedy and self.model_config.greedy_collision_mask)
        positions = _as_tensor(agent_pos.reshape(-1, 2), device)[index] if masks_collisions else None  # [G, K, 2]
        decision = self.actor.act(memory, member, greedy=greedy, generator=self._generator(device), allowed=allowed,
                                  positions=positions)
        rows = _as_tensor(gi.agent_group, device)  # [B]
        cols = _as_tensor(gi.agent_order, device)  # [B]
        values = q_taken = None
        if with_values:
            q_all = self.critic(memory, member, decision.actions)  # [G, K, A]
            probs = torch.softmax(decision.logits, dim=-1)
            values = expected_q(q_all, probs)[rows, cols].float().cpu().numpy().reshape(n_envs, n_agents)
            q_taken = taken_q(q_all, decision.actions)[rows, cols].float().cpu().numpy().reshape(n_envs, n_agents)
        actions = decision.actions[rows, cols]  # [B]
        return PolicyOutput(
            actions=actions.cpu().numpy().reshape(n_envs, n_agents),
            log_prob=decision.log_prob[rows, cols].float().cpu().numpy().reshape(n_envs, n_agents),
            groups=groups,
            values=values,
            q_taken=q_taken,
            hidden=self.remember_actions(new_hidden, actions).float().cpu().numpy().reshape(n_envs, n_agents, -1),
        )

    def _encode_and_group(
        self, grid: torch.Tensor, box_mask: torch.Tensor, agent_pos: np.ndarray, hidden: np.ndarray,
        random_copies: np.ndarray | None = None,
    ) -> tuple[torch.Tensor, GroupAssignment, torch.Tensor]:
        # grid [E(, N), C, 11, 11], box_mask, agent_pos [E, N, 2], hidden [E, N, H] -> codes [B, d], groups, hidden [B, H].
        batch = agent_pos.shape[0] * agent_pos.shape[1]
        encoder = self._inference_forwards.get("obs_encoder", self.obs_encoder)
        codes = encoder(grid.reshape(batch, *grid.shape[-3:]), box_mask.reshape(batch, -1))  # [B, d]
        affect_t, recurrent_t = self._hidden_tensors(hidden, batch)
        # The scorers read the codes themselves (they are trained on them, learner.scoring_update).
        sigma, pairs, w, new_affect = self._score(codes, affect_t, agent_pos)
        tokens, new_recurrent = self.tokens(codes, recurrent_t, agent_indices(*agent_pos.shape[:2], self.device))
        hs, kept = self.affect.hidden_size, self._group_size
        cfg = self.grouping_config
        previous = np.asarray(hidden)[..., hs : hs + kept].reshape(batch, kept)  # [B, Dk]: group id + 1, steps grouped
        if kept:  # hysteresis and lifetime: the pairs grouped at the previous step keep their edges a while
            age = previous[:, 1] if kept > 1 else None
            w = kept_scores(pairs, w, previous[:, 0], cfg.keep_margin, age, cfg.min_group_lifetime)
        if random_copies is not None and self.grouping_config.mode is GroupingMode.AUTO:  # auto: pairs and w are set
            sigma, w = randomised_scores(self._rng, sigma, pairs, w, np.asarray(random_copies, bool))  # type: ignore[arg-type]
        groups = group_agents(self._acting_grouping, agent_pos, sigma, pairs, w)
        columns = [groups.group_id.reshape(-1, 1) + 1]  # [B, 1]
        if kept > 1:
            age = group_ages(groups.group_id, previous[:, 1].reshape(groups.group_id.shape))
            columns.append(age.reshape(-1, 1))
        group_column = _as_tensor(np.concatenate(columns, axis=1)[:, :kept], self.device).to(new_affect.dtype)
        new_hidden = torch.cat([new_affect, group_column, new_recurrent.to(new_affect.dtype)], dim=-1)  # [B, H]
        return tokens, groups, new_hidden

    @torch.inference_mode()
    def form_groups(
        self, grid: np.ndarray, box_mask: np.ndarray, agent_pos: np.ndarray, hidden: np.ndarray,
        random_copies: np.ndarray | None = None,
    ) -> GroupAssignment:
        """The groups :meth:`act` would form in these states (same inputs), without deciding any action:
        what a rollout records for the final state of a truncated episode (``learner.batch.FinalStates``)."""
        grid_t, mask_t = _as_tensor(grid, self.device), _as_tensor(box_mask, self.device)
        agent_pos = np.asarray(agent_pos)
        check_act_inputs(self.model_config, grid_t, mask_t, agent_pos)
        return self._encode_and_group(grid_t, mask_t, agent_pos, hidden, random_copies)[1]

    def _act_on_q(
        self, grid: torch.Tensor, box_mask: torch.Tensor, n_envs: int, n_agents: int, hidden: np.ndarray, greedy: bool
    ) -> PolicyOutput:
        # grid [B, C, 11, 11], box_mask [B, x]: epsilon-greedy on Q(o_i, .), every agent its own group.
        from learner.agent_nets import agent_q
        from learner.q_acting import epsilon_greedy, single_groups

        affect, memory = self._hidden_tensors(hidden, grid.shape[0])
        q, _, allowed, state = agent_q(self, grid, box_mask, memory, agent_indices(n_envs, n_agents, self.device))
        assert self.q_epsilon is not None
        actions, log_prob = epsilon_greedy(q, allowed, self.q_epsilon, greedy, self._generator(self.device))
        hidden = self.remember_actions(torch.cat([affect, state.to(affect.dtype)], dim=-1), actions)
        hidden = hidden.cpu().numpy().reshape(n_envs, n_agents, -1)
        shape = (n_envs, n_agents)
        return PolicyOutput(
            actions=actions.cpu().numpy().reshape(shape), log_prob=log_prob.float().cpu().numpy().reshape(shape),
            groups=single_groups(n_envs, n_agents), values=None,
            q_taken=q.gather(-1, actions[:, None])[:, 0].float().cpu().numpy().reshape(shape), hidden=hidden,
        )

    def prepare(self, grid: torch.Tensor, box_mask: torch.Tensor, recurrent: torch.Tensor | None = None,
                agent: torch.Tensor | None = None) -> AgentObservations:
        """The weight-free part of every pass: grid [B, C, 11, 11], box_mask [B, x], the recurrent state each
        agent acted with [B, Dr] (None: zeros, a fresh episode), each agent's index in its copy [B] (None: zeros,
        which a policy with ``model.agent_ids`` refuses) -> prepared observations."""
        if agent is None and self.agent_embed is not None:
            raise ValueError("model.agent_ids needs each agent's index: prepare(..., agent=)")
        if recurrent is None:
            recurrent = torch.zeros(grid.shape[0], self.recurrent_size, device=grid.device)
        return prepare_observations(self.obs_encoder, grid, box_mask, self.model_config.mask_wall_moves, recurrent,
                                    agent)

    def evaluate(
        self,
        grid: torch.Tensor,
        box_mask: torch.Tensor,
        index: torch.Tensor,
        mask: torch.Tensor,
        actions: torch.Tensor,
        *,
        critic_trains_encoder: bool = True,
    ) -> GroupEvaluation:
        """Teacher-forced pass: grid [B, C, 11, 11], box_mask [B, x], index/mask [G, K], actions [G, K]
        (:meth:`evaluate_prepared` on :meth:`prepare`'s observations)."""
        return self.evaluate_prepared(self.prepare(grid, box_mask), index, mask, actions,
                                      critic_trains_encoder=critic_trains_encoder)

    def evaluate_prepared(
        self,
        obs: AgentObservations,
        index: torch.Tensor,
        mask: torch.Tensor,
        actions: torch.Tensor,
        *,
        critic_trains_encoder: bool = True,
        positions: torch.Tensor | None = None,
    ) -> GroupEvaluation:
        """Teacher-forced pass over B prepared observations: index/mask [G, K] into them, actions [G, K];
        ``positions`` int [G, K, 2], the members' cells, which ``model.mask_collisions`` needs.

        With ``critic_trains_encoder=False`` the critic reads a detached copy of the group
        encoding: its TD and decomposition gradients then do not reach the shared encoders,
        which are shaped by the actor and the auxiliary loss alone.
        """
        codes = self.observation_codes(obs)  # [B, d]
        encoded = self.group_encoder(codes[index], mask)  # [G, K, d]
        critic_memory = encoded if critic_trains_encoder else encoded.detach()
        allowed = None if obs.allowed is None else obs.allowed[index]
        return GroupEvaluation(
            codes=codes,
            encoded=encoded,
            logits=self.actor(encoded, mask, actions, allowed,
                              positions if self.model_config.mask_collisions else None),
            q=self.critic(critic_memory, mask, actions),
            aux=self.group_encoder.reconstruct(encoded),
            value=float32(self.value_head, encoded)[..., 0],
            allowed=allowed,
        )

    def available_actions(self, grid: torch.Tensor, index: torch.Tensor) -> torch.Tensor | None:
        """bool [G, K, A] available actions of the agents ``index`` [G, K] of the flat batch grid [B, C, 11, 11]
        (None when ``mask_wall_moves`` is off)."""
        if not self.model_config.mask_wall_moves:
            return None
        return wall_moves_allowed(grid)[index]

    def state_values(self, obs: AgentObservations, index: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """The value head alone: prepared observations of B agents, index/mask [G, K] -> V [G, K]."""
        codes = self.observation_codes(obs)  # [B, d]
        return float32(self.value_head, self.group_encoder(codes[index], mask))[..., 0]

    def mix(
        self,
        q_group: torch.Tensor,
        encoded: torch.Tensor,
        mask: torch.Tensor,
        group_env: torch.Tensor,
        entities: EntitySets,
    ) -> torch.Tensor:
        """Q_tot [Bs] of Bs states from Q_g [G], encodings [G, K, d], mask [G, K], group_env [G].

        Always in float32 (outside any autocast region): Q_tot is the TD loss's output head."""
        with torch.autocast(q_group.device.type, enabled=False):
            return self.mixer(q_group.float(), group_states(encoded.float(), mask), group_env,
                              self.state_encoder(entities))
