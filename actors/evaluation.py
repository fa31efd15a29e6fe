"""Evaluation of a policy: success and reach rate over a fixed set of episodes, with 95% intervals.

Evaluation plays the scenario's own start distribution with the environment's own rewards: never the
training harness's curriculum or shaping. Its episode seeds are the caller's; the service and
``sosmarl eval`` use seeds disjoint from every training worker's (``EVAL_SEED``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import numpy as np
import torch

from actors.eval_seed import EVAL_SEED
from actors.group_report import GroupReport, pair_index, pair_position
from actors.probe import ProbeWorker
from actors.probe_types import ProbeConfig
from env_server.core import BoxPushCore
from env_server.scenarios import Scenario, build_layout
from learner.policy import Policy, PolicyOutput
from learner.weights_io import policy_from_bytes

__all__ = ["EVAL_SEED", "EvalResult", "Episodes", "coupled_pairs", "evaluate_policy", "evaluate_weights",
           "mean_interval", "play_episodes", "wilson_interval"]


def wilson_interval(successes: int, trials: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a binomial rate (sound at 0% and 100%, unlike the normal one)."""
    if trials == 0:
        return (0.0, 1.0)
    p = successes / trials
    centre = (p + z * z / (2 * trials)) / (1 + z * z / trials)
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / (1 + z * z / trials)
    # The interval always holds p itself (rounding can put a bound a hair inside 0% or 100%).
    return (min(p, max(0.0, centre - half)), max(p, min(1.0, centre + half)))


def mean_interval(values: np.ndarray, z: float = 1.96) -> tuple[float, float]:
    """95% normal interval of a mean (nan, nan without values; a point with one)."""
    if values.size == 0:
        return (float("nan"), float("nan"))
    mean = float(values.mean())
    if values.size == 1:
        return (mean, mean)
    half = z * float(values.std(ddof=1)) / math.sqrt(values.size)
    return (mean - half, mean + half)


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
    success: np.ndarray | None = None
    """bool [episodes]: per-episode success (None where only the summary travelled)."""
    reach: np.ndarray | None = None
    """float32 [episodes]: per-episode fraction of boxes delivered."""
    length: np.ndarray | None = None
    """int32 [episodes]: per-episode steps."""
    groups: dict[str, object] | None = None
    """The grouping report against the counterfactual truth (``actors.group_report``), when asked for."""

    def summary(self) -> dict[str, object]:
        """Rates, means and 95% intervals as plain data (``sosmarl eval --json``)."""
        out: dict[str, object] = {
            "episodes": self.episodes, "version": self.version, "success_rate": self.success_rate,
            "reach_rate": self.reach_rate, "mean_return": self.mean_return, "mean_length": self.mean_length,
        }
        if self.success is not None and self.reach is not None and self.length is not None:
            finished = self.length[self.success].astype(np.float64)
            out["success_ci95"] = list(wilson_interval(int(self.success.sum()), self.episodes))
            out["reach_ci95"] = list(mean_interval(self.reach.astype(np.float64)))
            out["mean_steps_to_finish"] = float(finished.mean()) if finished.size else None
            ci = mean_interval(finished)
            out["steps_to_finish_ci95"] = None if not finished.size else list(ci)
        if self.groups is not None:
            out.update(self.groups)
        return out


def evaluate_policy(
    policy: Policy, version: int, scenario: Scenario, map_seed: int, episodes: int, seed: int, greedy: bool = True,
    *, group_report: bool = False,
) -> EvalResult:
    """Play ``episodes`` episodes at once (one copy each) until every copy has finished once; with
    ``group_report`` also label every live step with the probe's truth and report how the policy's groups
    match it (``actors.group_report``: one counterfactual sweep per copy and step, so off in training)."""
    layout = build_layout(scenario, map_seed)
    core = BoxPushCore(layout, n_envs=episodes, mode=scenario.mode, max_steps=scenario.max_steps,
                       obs_boxes=policy.model_config.obs_boxes, seed=seed, auto_reset=False,
                       far_boxes=policy.model_config.far_boxes)
    report = GroupReport(policy.grouping_config.mode.value) if group_report else None
    hook = None
    if report is not None:
        truth = ProbeWorker(layout, ProbeConfig(neighbour_distance=policy.grouping_config.neighbour_distance),
                            mode=scenario.mode, obs_boxes=policy.model_config.obs_boxes,
                            far_boxes=policy.model_config.far_boxes)
        hook = partial(_record_groups, report, core, truth)
    played = play_episodes(core, policy, greedy, before_step=hook)
    return EvalResult(version, episodes, float(played.success.mean()), float(played.reach.mean()),
                      float(played.returns.mean()), float(played.length.mean()), played.success, played.reach,
                      played.length, None if report is None else report.summary())


def _record_groups(report: GroupReport, core: BoxPushCore, truth: ProbeWorker, out: PolicyOutput,
                   live: np.ndarray) -> None:
    report.record(out.groups.group_id, coupled_pairs(core, truth, out.actions, live), live)


@dataclass(frozen=True)
class Episodes:
    """One episode per copy of a core, played to its end."""

    success: np.ndarray
    """bool [E]: every box delivered."""
    reach: np.ndarray
    """float32 [E]: fraction of boxes delivered."""
    length: np.ndarray
    """int32 [E]: steps."""
    returns: np.ndarray
    """float32 [E]: undiscounted env return."""
    discounted: np.ndarray
    """float64 [E]: env return discounted by the ``gamma`` of ``play_episodes``."""


def play_episodes(
    core: BoxPushCore, policy: Policy, greedy: bool, *, gamma: float = 1.0,
    before_step: Callable[[PolicyOutput, np.ndarray], None] | None = None,
) -> Episodes:
    """Play one episode in every copy of ``core`` (built with ``auto_reset=False``, its copies at their starts)
    until all have ended; ``before_step(decision, live bool [E])`` sees each decision before it is stepped."""
    n = core.n_envs
    hidden = policy.initial_hidden(n, core.layout.n_agents)
    done = np.zeros(n, bool)
    returns = np.zeros(n, np.float32)
    discounted = np.zeros(n)
    discount = np.ones(n)
    success = np.zeros(n, bool)
    reach = np.zeros(n, np.float32)
    length = np.zeros(n, np.int32)
    policy.eval()
    with torch.no_grad():
        while not done.all():
            obs = core.observe()
            out = policy.act(obs.grid, obs.box_mask, core.state().agent_pos, hidden, greedy=greedy, with_values=False)
            if before_step is not None:
                before_step(out, ~done)
            # Finished copies keep stepping (their results are ignored): one batched call for all.
            res = core.step(out.actions)
            hidden = out.hidden
            live = ~done
            returns[live] += res.reward[live]
            discounted[live] += discount[live] * res.reward[live]
            discount[live] *= gamma
            ended = live & (res.terminated | res.truncated)
            success[ended], reach[ended], length[ended] = res.success[ended], res.reach_rate[ended], res.steps[ended]
            done |= ended
    return Episodes(success, reach, length, returns, discounted)


def coupled_pairs(core: BoxPushCore, truth: ProbeWorker, actions: np.ndarray, live: np.ndarray) -> np.ndarray:
    """bool [E, P]: the pairs of ``pair_index(N)`` that the probe finds coupled (related > 0) in each live copy's
    current state under the joint action int [E, N] about to be taken (False in finished copies)."""
    n_agents = actions.shape[1]
    coupled = np.zeros((core.n_envs, len(pair_index(n_agents))), bool)
    for e in np.flatnonzero(live):
        labels = truth.step_labels(core.snapshot(int(e)), actions[e])
        hit = labels.pairs[labels.related > 0]  # [K, 2] local agent ids (one copy: e = 0 in the flat ids)
        coupled[e, pair_position(hit, n_agents)] = True
    return coupled


def evaluate_weights(
    weights: bytes, scenario: Scenario, map_seed: int, episodes: int, seed: int, threads: int = 1
) -> EvalResult:
    """Rebuild a policy from published weights and evaluate it (the body of the evaluation task)."""
    torch.set_num_threads(threads)
    policy, version = policy_from_bytes(weights)
    return evaluate_policy(policy, version, scenario, map_seed, episodes, seed)
