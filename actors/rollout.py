"""Rollout worker: E copies of the world stepped by a CPU replica of the policy.

Plain Python (no Ray inside): the Ray actor in ``actors/ray_actors.py`` wraps
it. Each :meth:`RolloutWorker.rollout` call steps every copy T times,
grouping and acting every step, and returns one fixed-size time-major
:class:`~learner.batch.TrajectoryBatch` plus the probe windows sampled from it.
Copies reset themselves when their episode ends (auto-reset), so a batch may
span episode boundaries; ``terminated`` / ``truncated`` mark them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from env_server.core import BoxPushCore
from env_server.scenarios import Scenario, build_layout
from learner.batch import EpisodeStats, TrajectoryBatch
from learner.config import GroupingConfig, ModelConfig
from learner.policy import Policy, PolicyOutput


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
        layout = build_layout(scenario, settings.map_seed)
        self.core = BoxPushCore(
            layout,
            n_envs=settings.n_envs,
            mode=scenario.mode,
            max_steps=scenario.max_steps,
            obs_boxes=model.obs_boxes,
            seed=settings.seed,
            auto_reset=True,
        )
        self.policy = Policy(model, grouping, seed=settings.seed)
        self.policy.eval()
        self.version = -1  # no weights loaded yet: the policy's own initialisation
        e, n = settings.n_envs, layout.n_agents
        self._hidden = self.policy.initial_hidden(e, n)
        self._return = np.zeros(e, np.float32)
        self._pending: PolicyOutput | None = None  # decision for the current state, made at the end of the last batch
        self.env_steps = 0

    def set_weights(self, data: bytes) -> int:
        """Load published weights; returns their version."""
        self.version = self.policy.load_weights(data)
        self._pending = None  # the cached decision came from older weights
        return self.version

    def rollout(self) -> TrajectoryBatch:
        """Step every copy T times; one batch sampled entirely with weights ``self.version``."""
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

        for t in range(steps + 1):
            state = core.state()
            out = self._pending
            obs = core.observe()
            if out is None:
                out = self.policy.act(obs.grid, obs.box_mask, state.agent_pos, self._hidden)
            grid[t], box_mask[t] = obs.grid, obs.box_mask
            agent_pos[t], last_action[t] = state.agent_pos, state.last_action
            box_pos[t], delivered[t], potential[t] = state.box_pos, state.delivered, state.potential
            group_id[t], order[t] = out.groups.group_id, out.groups.order
            if t == steps:
                self._pending = out  # the next batch starts from this very decision
                break
            self._pending = None
            actions[t], log_prob[t] = out.actions, out.log_prob
            res = core.step(out.actions)
            reward[t], terminated[t], truncated[t] = res.reward, res.terminated, res.truncated
            self._return += res.reward
            self._hidden = out.hidden
            done = res.terminated | res.truncated
            if done.any():
                idx = np.flatnonzero(done)
                finished.append(
                    EpisodeStats(
                        self._return[idx].copy(), res.success[idx].copy(), res.reach_rate[idx].copy(),
                        res.steps[idx].astype(np.int32),
                    )
                )
                self._return[idx] = 0.0
                self._hidden[idx] = 0.0  # a new episode's affect history starts empty
        self.env_steps += steps * e
        return TrajectoryBatch(
            grid=grid, box_mask=box_mask, agent_pos=agent_pos, last_action=last_action, box_pos=box_pos,
            delivered=delivered, potential=potential, group_id=group_id, order=order, actions=actions,
            log_prob=log_prob, reward=reward, terminated=terminated, truncated=truncated,
            policy_version=self.version, worker_id=self.worker_id, height=core.layout.height,
            width=core.layout.width, episodes=EpisodeStats.concat(finished),
        )
