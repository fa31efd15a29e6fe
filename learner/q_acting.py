"""Epsilon-greedy acting on per-agent Q-values (QMIX / VDN): what a Policy does when its weights say so.

A QMIX learner publishes its weights with ``acting`` metadata {"rule": "epsilon_greedy_q", "epsilon": e},
the exploration rate of the schedule at the env steps it has consumed; a Policy that loads them
(rollout workers, evaluation, render, the policy server) then acts through :func:`q_act` instead of
sampling its actor. Greedy play (evaluation) takes argmax_a Q(o_i, a) over the available actions;
sampling takes a uniformly random available action with probability epsilon (pymarl's
``EpsilonGreedyActionSelector``, with unavailable actions never drawn).
"""

from __future__ import annotations

import json

import numpy as np
import torch

from learner.config import ConfigError
from learner.grouping import GroupAssignment
from learner.networks.action_mask import mask_logits

ACTING_KEY = "acting"
"""Metadata key of the acting rule in saved policy weights."""
EPSILON_GREEDY_Q = "epsilon_greedy_q"


def acting_metadata(epsilon: float) -> dict[str, str]:
    """The metadata entry that makes a loaded Policy act epsilon-greedily on its per-agent Q."""
    return {ACTING_KEY: json.dumps({"rule": EPSILON_GREEDY_Q, "epsilon": float(epsilon)})}


def epsilon_of(metadata: dict[str, str]) -> float | None:
    """The epsilon of saved weights that act on Q (None: they act with the actor)."""
    raw = metadata.get(ACTING_KEY)
    if raw is None:
        return None
    try:
        rule = json.loads(raw)
        if rule["rule"] != EPSILON_GREEDY_Q:
            raise ValueError(rule["rule"])
        return float(rule["epsilon"])
    except (ValueError, KeyError, TypeError) as err:
        raise ConfigError(f"policy weights carry an unknown acting rule {raw!r} ({err})") from None


def epsilon_greedy(
    q: torch.Tensor, allowed: torch.Tensor | None, epsilon: float, greedy: bool, generator: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """Actions int64 [B] and their behaviour log-probabilities [B] from Q [B, A] and ``allowed`` bool [B, A].

    P(a) = epsilon / |allowed| + (1 - epsilon) [a = argmax over allowed Q] (epsilon = 0 when greedy)."""
    if allowed is None:
        allowed = torch.ones_like(q, dtype=torch.bool)
    best = mask_logits(q, allowed).argmax(dim=-1)  # [B]
    eps = 0.0 if greedy else float(epsilon)
    n_allowed = allowed.sum(-1).clamp(min=1)  # [B]
    if eps > 0.0:
        # A uniform draw over the allowed actions: argmax of uniform noise restricted to them.
        noise = torch.rand(q.shape, generator=generator, device=q.device).masked_fill(~allowed, -1.0)
        random_action = noise.argmax(dim=-1)
        explore = torch.rand(q.shape[0], generator=generator, device=q.device) < eps
        actions = torch.where(explore, random_action, best)
    else:
        actions = best
    prob = eps / n_allowed.to(q.dtype) + (1.0 - eps) * (actions == best).to(q.dtype)
    return actions, torch.log(prob)


def single_groups(n_envs: int, n_agents: int) -> GroupAssignment:
    """Every agent its own group (grouping ``none``): group id = agent id, order 0."""
    group_id = np.broadcast_to(np.arange(n_agents, dtype=np.int64), (n_envs, n_agents)).copy()
    zeros = np.zeros((n_envs, n_agents), np.int64)
    return GroupAssignment(group_id, zeros, zeros.astype(np.float32))
