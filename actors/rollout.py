"""Rollout worker: E copies of the world stepped by a CPU replica of the policy.

Plain Python (no Ray inside): the Ray actor in ``actors/ray_actors.py`` wraps
it. Each :meth:`RolloutWorker.rollout` call steps every copy T times,
grouping and acting every step, and returns one fixed-size time-major
:class:`~learner.batch.TrajectoryBatch` plus the probe windows sampled from it.
Copies reset themselves when their episode ends (auto-reset), so a batch may
span episode boundaries; ``terminated`` / ``truncated`` mark them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from actors.curriculum import ExplorationConfig, StartCurriculum
from actors.probe_types import ProbeRequest
from actors.shaping import PushCellShaping
from env_server.client import EnvClient, spec_for_scenario
from env_server.core import BoxPushCore
from env_server.scenarios import Scenario, build_layout
from env_server.state import StepResult
from common.seeds import Stream, stream_seed
from learner.batch import EpisodeStats, FinalStates, TrajectoryBatch
from learner.config import ConfigError, GroupingConfig, GroupingMode, ModelConfig
from learner.grouping import random_group_copies
from learner.phase_clock import PhaseClock
from learner.policy import Policy, PolicyOutput
from learner.weights_io import load_weights
from protos.transport import ClientAuth


@dataclass(frozen=True)
class RolloutSettings:
    """What one rollout worker needs besides the scenario and the model."""

    n_envs: int
    """E: environment copies stepped together."""
    rollout_length: int
    """T: transitions per batch."""
    seed: int
    """Seed of the copies' episodes and of the policy's sampling."""
    map_seed: int
    """Seed of the scenario's map (the same for every worker: one map per run)."""
    threads: int = 1
    """torch intra-op threads of this worker."""
    probe_fraction: float = 0.0
    """Fraction of (copy, step) pairs of a batch that end a probe window (0 = no probe requests)."""
    probe_window: int = 8
    """W: steps per probe window, at most (a window never crosses an episode start or the batch start)."""
    exploration: ExplorationConfig = field(default_factory=lambda: ExplorationConfig(shaping_coef=0.0, curriculum=False))
    """Shaping and start curriculum of the training episodes (off unless given: a run passes its
    ``explore`` config, see ``actors.run_config.rollout_settings``; evaluation never uses them)."""
    gamma: float = 0.99
    """Discount of the shaping term F = gamma Phi(s') - Phi(s) (the learner's gamma)."""
    env_address: str = ""
    """host:port of an env server to step the copies on (``rollout.env_address``); empty = in-process."""
    env_tls_ca: str = ""
    """CA certificate (PEM file) for a TLS env server; empty = plaintext."""


def _make_core(scenario: Scenario, settings: RolloutSettings, obs_boxes: int, far_boxes: bool) -> BoxPushCore | EnvClient:
    """The worker's E copies: in this process, or on the env server ``settings.env_address`` (same map, same
    seeds: the remote copies step exactly as the local ones would)."""
    # the worker resets finished copies itself, after reading their final state: no auto-reset
    if settings.env_address:
        spec = spec_for_scenario(scenario, n_envs=settings.n_envs, seed=settings.seed, map_seed=settings.map_seed,
                                 obs_boxes=obs_boxes, auto_reset=False, far_boxes=far_boxes)
        return EnvClient(settings.env_address, spec, auth=ClientAuth(tls_ca=settings.env_tls_ca))
    return BoxPushCore(build_layout(scenario, settings.map_seed), n_envs=settings.n_envs, mode=scenario.mode,
                       max_steps=scenario.max_steps, obs_boxes=obs_boxes, seed=settings.seed, auto_reset=False,
                       far_boxes=far_boxes)


class RolloutWorker:
    """Steps E copies with a policy replica and returns trajectory batches."""

    def __init__(
        self,
        worker_id: int,
        scenario: Scenario,
        settings: RolloutSettings,
        model: ModelConfig,
        grouping: GroupingConfig,
    ) -> None:
        torch.set_num_threads(settings.threads)
        self.worker_id = worker_id
        self.settings = settings
        self.core = _make_core(scenario, settings, model.obs_boxes, model.far_boxes)
        if self.core.far_boxes != model.far_boxes:  # a server that predates the field hosts the window only
            raise ConfigError(f"model.far_boxes is {model.far_boxes} but the env server at {settings.env_address} "
                              f"hosts far_boxes={self.core.far_boxes} (an older server?)")
        layout = self.core.layout
        explore = settings.exploration
        self.shaping = (
            PushCellShaping(layout.walls, self.core.best_push_dir, explore.shaping_coef, explore.shaping_cap,
                            explore.shaping_box_weight, self.core.potential)
            if explore.shaping_coef > 0 else None
        )
        self.curriculum = StartCurriculum(explore, self.core, seed=stream_seed(settings.seed, Stream.CURRICULUM))
        if self.curriculum.active:
            self.curriculum.restart(np.arange(settings.n_envs))
        self._phi = self._potential()  # [E] Phi of each copy's current state
        self.policy = Policy(model, grouping, seed=settings.seed)
        self.policy.eval()
        self.version = -1  # no weights loaded yet: the policy's own initialisation
        e, n = settings.n_envs, layout.n_agents
        self._hidden = self.policy.initial_hidden(e, n)
        # [E] the copies that group at random in training (grouping.train_random_share; None: none of them)
        self._random_copies = (random_group_copies(e, grouping.train_random_share)
                               if grouping.mode is GroupingMode.AUTO else None)
        self._return = np.zeros(e, np.float32)
        self._rng = np.random.default_rng(settings.seed)
        self._pending: PolicyOutput | None = None  # decision for the current state, made at the end of the last batch
        self.env_steps = 0
        self.phases: dict[str, float] = {}
        """Wall seconds of the last batch's phases: ``env`` (stepping, observing, resets, shaping),
        ``inference`` (the policy's grouping and decoding) and ``probes`` (sampling probe windows)."""

    def close(self) -> None:
        """Release a remote environment (an idle one is reaped by its server anyway)."""
        if isinstance(self.core, EnvClient):
            self.core.close()

    def _potential(self) -> np.ndarray:
        """float32 [E]: the shaping potential of every copy's current state (zeros without shaping)."""
        if self.shaping is None:
            return np.zeros(self.core.n_envs, np.float32)
        state = self.core.state()
        return self.shaping.potential(state.agent_pos, state.box_pos, state.delivered, state.potential)

    @property
    def curriculum_radius(self) -> int:
        """The start radius of curriculum episodes (-1 once the starts are the scenario's own)."""
        return self.curriculum.radius if self.curriculum.active else -1

    def set_weights(self, data: bytes) -> int:
        """Load published weights; returns their version."""
        self.version = load_weights(self.policy, data)
        self._pending = None  # the cached decision came from older weights
        return self.version

    def rollout(self) -> TrajectoryBatch:
        """Step every copy T times; one batch sampled entirely with weights ``self.version``."""
        return self.rollout_with_probes()[0]

    def rollout_with_probes(self) -> tuple[TrajectoryBatch, list[ProbeRequest]]:
        """One batch and the probe windows sampled from it (``probe_fraction`` of its steps)."""
        steps, core = self.settings.rollout_length, self.core
        e, n, m = core.n_envs, core.n_agents, core.n_boxes
        c, x = core.n_channels, core.obs_boxes
        win = core.observe().grid.shape[-1]
        grid = np.empty((steps + 1, e, n, c, win, win), np.uint8)
        box_mask = np.empty((steps + 1, e, n, x), bool)
        agent_pos = np.empty((steps + 1, e, n, 2), np.int16)
        last_action = np.empty((steps + 1, e, n), np.int8)
        box_pos = np.empty((steps + 1, e, m, 2), np.int16)
        delivered = np.empty((steps + 1, e, m), bool)
        potential = np.empty((steps + 1, e, m), np.int32)
        group_id = np.empty((steps + 1, e, n), np.int64)
        order = np.empty((steps + 1, e, n), np.int64)
        actions = np.empty((steps, e, n), np.int64)
        log_prob = np.empty((steps, e, n), np.float32)
        reward = np.empty((steps, e), np.float32)
        terminated = np.empty((steps, e), bool)
        truncated = np.empty((steps, e), bool)
        finished: list[EpisodeStats] = []
        finals: list[FinalStates] = []
        episode_t = np.empty((steps + 1, e), np.int32)  # each copy's episode step counter at each row
        hidden_in = np.empty((steps + 1, e, n, self._hidden.shape[-1]), np.float32)  # the hidden state fed to act

        clock = PhaseClock()
        for t in range(steps + 1):
            state = core.state()
            out = self._pending
            obs = core.observe()
            if out is None:
                clock.lap("env")
                out = self.policy.act(obs.grid, obs.box_mask, state.agent_pos, self._hidden,
                                      random_copies=self._random_copies)
                clock.lap("inference")
            grid[t], box_mask[t] = obs.grid, obs.box_mask
            agent_pos[t], last_action[t] = state.agent_pos, state.last_action
            box_pos[t], delivered[t], potential[t] = state.box_pos, state.delivered, state.potential
            group_id[t], order[t] = out.groups.group_id, out.groups.order
            episode_t[t], hidden_in[t] = core.steps, self._hidden
            if t == steps:
                self._pending = out  # the next batch starts from this very decision
                break
            self._pending = None
            actions[t], log_prob[t] = out.actions, out.log_prob
            res = core.step(out.actions)
            # Shaping on the state before any reset: F = gamma Phi(s') - Phi(s), Phi(terminal) = 0.
            phi_next = np.where(res.terminated, 0.0, self._potential()).astype(np.float32)
            reward[t] = res.reward + self.settings.gamma * phi_next - self._phi
            terminated[t], truncated[t] = res.terminated, res.truncated
            self._return += res.reward  # the environment's own return: what the service reports
            self._hidden = out.hidden
            done = res.terminated | res.truncated
            self._phi = phi_next
            if done.any():
                cut = np.flatnonzero(res.truncated & ~res.terminated)
                if cut.size:  # keep the state the episode ended in: the reset below overwrites it
                    clock.lap("env")
                    finals.append(self._final_states(t, cut, out.hidden))
                    clock.lap("inference")
                finished.append(self._restart(np.flatnonzero(done), res))
        first_step = self.env_steps
        self.env_steps += steps * e
        affect_in, recurrent = self.policy.split_hidden(hidden_in)  # [T+1, E, N, Hs], [T+1, E, N, Dr]
        rows = {"grid": grid, "box_mask": box_mask, "agent_pos": agent_pos, "last_action": last_action,
                "box_pos": box_pos, "delivered": delivered, "potential": potential, "group_id": group_id,
                "order": order, "recurrent": np.ascontiguousarray(recurrent)}
        batch = TrajectoryBatch(
            **rows, actions=actions, log_prob=log_prob, reward=reward, terminated=terminated, truncated=truncated,
            policy_version=self.version, worker_id=self.worker_id, height=core.layout.height,
            width=core.layout.width, episodes=EpisodeStats.concat(finished),
            final=FinalStates.concat(finals, {name: x[0] for name, x in rows.items()}),
            scenario_starts=not self.curriculum.active,
        )
        clock.lap("env")
        requests = self._probe_requests(batch, episode_t, affect_in, first_step)
        clock.lap("probes")
        self.phases = clock.phases
        return batch, requests

    def _restart(self, idx: np.ndarray, res: StepResult) -> EpisodeStats:
        """Record the episodes that just ended in copies ``idx`` (with the curriculum too), reset those copies
        (curriculum starts where it runs) and clear their returns and affect histories; their stats."""
        core = self.core
        # Each box's delivered flag only where the start priorities learn from it (a full state copy).
        ended_delivered = core.state().delivered[idx] if self.curriculum.needs_delivered else None
        self.curriculum.record(idx, res.success[idx], ended_delivered, reach=res.reach_rate[idx])
        # A curriculum start with a shorter horizon begins its step counter late: its length is the difference.
        length = (res.steps[idx] - self.curriculum.start_step[idx]).astype(np.int32)
        core.reset(env_ids=idx)
        self.curriculum.restart(idx)
        self._phi = self._potential()
        stats = EpisodeStats(self._return[idx].copy(), res.success[idx].copy(), res.reach_rate[idx].copy(), length)
        self._return[idx] = 0.0
        self._hidden[idx] = 0.0  # a new episode's affect and recurrent histories start empty
        return stats

    def _final_states(self, t: int, envs: np.ndarray, hidden: np.ndarray) -> FinalStates:
        """The current (final, not yet reset) states of copies ``envs``, whose transition t was truncated, with
        the groups the policy forms there (``hidden`` [E, N, H]: its hidden state after acting at t, with which
        it would act there)."""
        obs, state = self.core.observe(), self.core.state()
        grid, box_mask, agent_pos = obs.grid[envs], obs.box_mask[envs], state.agent_pos[envs]
        groups = self.policy.form_groups(grid, box_mask, agent_pos, hidden[envs],
                                         None if self._random_copies is None else self._random_copies[envs])
        return FinalStates(
            step=np.full(envs.size, t, np.int64), env=envs.astype(np.int64), grid=grid, box_mask=box_mask,
            agent_pos=agent_pos.astype(np.int16), last_action=state.last_action[envs].astype(np.int8),
            box_pos=state.box_pos[envs].astype(np.int16), delivered=state.delivered[envs],
            potential=state.potential[envs].astype(np.int32), group_id=groups.group_id, order=groups.order,
            recurrent=np.ascontiguousarray(self.policy.split_hidden(hidden[envs])[1]),
        )

    def _probe_requests(
        self, batch: TrajectoryBatch, episode_t: np.ndarray, affect_in: np.ndarray, first_step: int
    ) -> list[ProbeRequest]:
        """Sample windows ending at ``probe_fraction`` of the (row, copy) pairs of the batch (``affect_in``
        [T+1, E, N, Hs]: the affect GRU's state fed to act at each row, from which the scorer's update replays)."""
        fraction, window = self.settings.probe_fraction, self.settings.probe_window
        if fraction <= 0.0:
            return []
        steps, n_envs = batch.steps, batch.n_envs
        ends = np.argwhere(self._rng.random((steps, n_envs)) < fraction)  # [R, 2] (row, copy)
        now = time.time()
        requests = []
        for t_end, e in ends:
            # Walk back while the episode counter stays consecutive: the window stays inside one episode.
            start = int(t_end)
            while start > 0 and t_end - start + 1 < window and episode_t[start - 1, e] == episode_t[start, e] - 1:
                start -= 1
            rows = slice(start, int(t_end) + 1)
            requests.append(ProbeRequest(
                key=(self.worker_id, int(e), first_step + int(t_end) * n_envs + int(e)),
                agent_pos=batch.agent_pos[rows, e].copy(),
                box_pos=batch.box_pos[rows, e].copy(),
                delivered=batch.delivered[rows, e].copy(),
                last_action=batch.last_action[rows, e].copy(),
                t=episode_t[rows, e].copy(),
                joint_actions=batch.actions[rows, e].astype(np.int8),
                hidden0=affect_in[start, e].copy(),
                created_at=now,
            ))
        return requests
