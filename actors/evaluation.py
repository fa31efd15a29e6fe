"""Greedy evaluation of a policy: success and reach rate over a fixed set of episodes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from env_server.core import BoxPushCore
from env_server.scenarios import Scenario, build_layout
from learner.policy import Policy


@dataclass(frozen=True)
class EvalResult:
    """Outcome of ``episodes`` greedy episodes."""

    version: int
    """Policy version evaluated."""
    episodes: int
    """Episodes played."""
    success_rate: float
    """Fraction of episodes with every box delivered."""
    reach_rate: float
    """Mean fraction of boxes delivered."""
    mean_return: float
    """Mean undiscounted team return."""
    mean_length: float
    """Mean episode length in steps."""


def evaluate_policy(
    policy: Policy, version: int, scenario: Scenario, map_seed: int, episodes: int, seed: int, greedy: bool = True
) -> EvalResult:
    """Play ``episodes`` episodes at once (one copy each) until every copy has finished once."""
    layout = build_layout(scenario, map_seed)
    core = BoxPushCore(layout, n_envs=episodes, mode=scenario.mode, max_steps=scenario.max_steps,
                       obs_boxes=policy.model_config.obs_boxes, seed=seed, auto_reset=False)
    hidden = policy.initial_hidden(episodes, layout.n_agents)
    done = np.zeros(episodes, bool)
    returns = np.zeros(episodes, np.float32)
    success = np.zeros(episodes, bool)
    reach = np.zeros(episodes, np.float32)
    length = np.zeros(episodes, np.int32)
    policy.eval()
    with torch.no_grad():
        while not done.all():
            obs = core.observe()
            out = policy.act(obs.grid, obs.box_mask, core.state().agent_pos, hidden, greedy=greedy, with_values=False)
            # Finished copies keep stepping (their results are ignored): one batched call for all.
            res = core.step(out.actions)
            hidden = out.hidden
            live = ~done
            returns[live] += res.reward[live]
            ended = live & (res.terminated | res.truncated)
            success[ended], reach[ended], length[ended] = res.success[ended], res.reach_rate[ended], res.steps[ended]
            done |= ended
    return EvalResult(version, episodes, float(success.mean()), float(reach.mean()), float(returns.mean()),
                      float(length.mean()))


def evaluate_weights(
    weights: bytes, scenario: Scenario, map_seed: int, episodes: int, seed: int, threads: int = 1
) -> EvalResult:
    """Rebuild a policy from published weights and evaluate it (the body of the evaluation task)."""
    torch.set_num_threads(threads)
    policy, version = Policy.from_bytes(weights)
    return evaluate_policy(policy, version, scenario, map_seed, episodes, seed)
