"""Trajectory batches from the world for the learner's tests, without the actors package.

:class:`WorldRollout` steps E copies of a scenario (``env_server``'s ``BoxPushCore``) with a fresh,
seeded :class:`~learner.policy.Policy` and records what the learner consumes (``learner/batch.py``,
time-major): T + 1 rows of observations, S_agent and S_env and of the groups the policy acted with, T
rows of the sampled joint actions with their behaviour log-probabilities, team rewards and
terminated / truncated flags, the episodes that ended, and the version of the weights that sampled
the batch (-1 until :meth:`WorldRollout.set_weights`). Copies restart when their episode ends and the
next batch goes on from the last row, with the decision taken there. No reward shaping, no start
curriculum, no probe windows: a rollout worker with its default settings makes the very same batches
(``tests/actors/test_rollout.py`` checks it).
"""

from __future__ import annotations

import numpy as np
import torch

from env_server.core import BoxPushCore
from env_server.scenarios import Scenario, build_layout, get_scenario
from learner.batch import EpisodeStats, FinalStates, TrajectoryBatch
from learner.config import GroupingConfig, ModelConfig
from learner.policy import Policy, PolicyOutput
from learner.rows import StateRows
from learner.weights_io import load_weights

ROW_FIELDS = {
    "grid": np.uint8, "box_mask": bool, "agent_pos": np.int16, "last_action": np.int8, "box_pos": np.int16,
    "delivered": bool, "potential": np.int32, "group_id": np.int64, "order": np.int64, "recurrent": np.float32,
}
"""The T + 1 row arrays of a batch and their dtypes."""
STEP_FIELDS = {"actions": np.int64, "log_prob": np.float32, "reward": np.float32, "terminated": bool, "truncated": bool}
"""The T transition arrays of a batch and their dtypes."""


class WorldRollout:
    """E copies of ``scenario`` played by a policy; :meth:`next_batch` returns T more steps of them."""

    def __init__(
        self,
        model: ModelConfig,
        grouping: GroupingConfig,
        scenario: str | Scenario = "close-1b2a-10",
        *,
        n_envs: int = 3,
        steps: int = 6,
        seed: int = 1,
        map_seed: int = 0,
    ) -> None:
        torch.set_num_threads(1)  # as a rollout worker does: tiny nets on a shared machine, one intra-op thread
        scenario = get_scenario(scenario) if isinstance(scenario, str) else scenario
        self.steps = steps
        self.core = BoxPushCore(build_layout(scenario, map_seed), n_envs=n_envs, mode=scenario.mode,
                                max_steps=scenario.max_steps, obs_boxes=model.obs_boxes, seed=seed, auto_reset=False)
        self.policy = Policy(model, grouping, seed=seed).eval()
        self.version = -1
        self._hidden = self.policy.initial_hidden(n_envs, self.core.n_agents)
        self._return = np.zeros(n_envs, np.float32)
        self._pending: PolicyOutput | None = None  # the decision at the last row of the previous batch

    def set_weights(self, data: bytes) -> int:
        """Play with published weights (a learner's ``weights()``) from now on; returns their version."""
        self.version = load_weights(self.policy, data)
        self._pending = None
        return self.version

    def next_batch(self) -> TrajectoryBatch:
        """T more steps of every copy, sampled with the weights of ``self.version``."""
        core = self.core
        rows: dict[str, list[np.ndarray]] = {name: [] for name in ROW_FIELDS}
        transitions: dict[str, list[np.ndarray]] = {name: [] for name in STEP_FIELDS}
        finished: list[EpisodeStats] = []
        finals: list[FinalStates] = []
        for t in range(self.steps + 1):
            state, out = core.state(), self._pending
            obs = core.observe()
            if out is None:
                out = self.policy.act(obs.grid, obs.box_mask, state.agent_pos, self._hidden)
            seen = {"grid": obs.grid, "box_mask": obs.box_mask, "group_id": out.groups.group_id,
                    "order": out.groups.order, "recurrent": self.policy.split_hidden(self._hidden)[1]}
            for name in ROW_FIELDS:
                rows[name].append(np.array(seen[name] if name in seen else getattr(state, name)))
            self._pending = out if t == self.steps else None
            if t == self.steps:
                break
            res = core.step(out.actions)
            for name, value in (("actions", out.actions), ("log_prob", out.log_prob), ("reward", res.reward),
                                ("terminated", res.terminated), ("truncated", res.truncated)):
                transitions[name].append(np.array(value))
            self._return += res.reward
            self._hidden = out.hidden
            ended = np.flatnonzero(res.terminated | res.truncated)
            cut = np.flatnonzero(res.truncated & ~res.terminated)
            if cut.size:  # the state the truncated episodes ended in, before the reset
                final_obs, final_state = core.observe(), core.state()
                groups = self.policy.form_groups(final_obs.grid[cut], final_obs.box_mask[cut],
                                                 final_state.agent_pos[cut], out.hidden[cut])
                seen = {"grid": final_obs.grid, "box_mask": final_obs.box_mask}
                fields = {name: (seen[name] if name in seen else getattr(final_state, name))[cut].astype(dtype)
                          for name, dtype in ROW_FIELDS.items() if name not in ("group_id", "order", "recurrent")}
                finals.append(FinalStates(step=np.full(cut.size, t, np.int64), env=cut.astype(np.int64), **fields,
                                          group_id=groups.group_id, order=groups.order,
                                          recurrent=self.policy.split_hidden(out.hidden[cut])[1]))
            if ended.size:
                core.reset(env_ids=ended)
                finished.append(EpisodeStats(self._return[ended].copy(), res.success[ended].copy(),
                                             res.reach_rate[ended].copy(), res.steps[ended].astype(np.int32)))
                self._return[ended] = 0.0
                self._hidden[ended] = 0.0  # a new episode's affect history starts empty
        arrays = {name: np.stack(rows[name]).astype(dtype, copy=False) for name, dtype in ROW_FIELDS.items()}
        arrays.update({name: np.stack(transitions[name]).astype(dtype, copy=False)
                       for name, dtype in STEP_FIELDS.items()})
        final = FinalStates.concat(finals, {name: arrays[name][0] for name in ROW_FIELDS})
        return TrajectoryBatch(**arrays, policy_version=self.version, worker_id=0, height=core.layout.height,
                               width=core.layout.width, episodes=EpisodeStats.concat(finished), final=final)


def recomputed_log_probs(policy: Policy, data: StateRows, batch: TrajectoryBatch) -> tuple[torch.Tensor, torch.Tensor]:
    """The learner's teacher-forced log-probabilities of ``batch``'s actions over all its transition rows (``data``:
    its rows, prepared by ``policy``) and the behaviour log-probabilities the rollout recorded for them."""
    from learner.networks.actor import action_log_prob
    from learner.rows import forward

    rows = np.arange(batch.steps * batch.n_envs)
    with torch.no_grad():
        fwd = forward(policy, data, rows, data.tensor(batch.actions.reshape(-1).astype(np.int64)))
        recomputed = action_log_prob(fwd.logits, fwd.actions)[fwd.mask]
    return recomputed, torch.from_numpy(batch.log_prob.reshape(-1))[fwd.index[fwd.mask]]
