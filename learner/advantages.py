"""Advantages and bootstrapped return targets (pure functions, time-major [T, E]).

Conventions of the return helpers: row t describes the transition s_t -> s_{t+1};
``next_values[t]`` is the target network's value of s_{t+1} (for SOS-MARL:
the target Q_tot at the greedy next joint action); ``terminated[t]`` stops
bootstrapping at t (the episode ended by termination); ``episode_end[t]``
(terminated or truncated) stops the recursion from reaching into the next
episode, while a truncated step still bootstraps from ``next_values[t]``.
The last row always bootstraps from ``next_values[T-1]``.
"""

from __future__ import annotations

import torch


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of x over the entries where mask is True (0 when none)."""
    weight = mask.to(x.dtype)
    return (x * weight).sum() / weight.sum().clamp(min=1.0)


def sequential_advantages(q_taken: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """A^m = Q^m - V^m, detached: q_taken [G, K] and values [G, K] -> [G, K]."""
    return (q_taken - values).detach()


def normalise_advantages(advantages: torch.Tensor, mask: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Zero mean, unit (population) std over the valid entries; padded entries become 0."""
    weight = mask.to(advantages.dtype)
    count = weight.sum().clamp(min=1.0)
    mean = (advantages * weight).sum() / count
    var = (((advantages - mean) * weight) ** 2).sum() / count
    return (advantages - mean) / (var.sqrt() + eps) * weight


def match_leader_scale(critic: torch.Tensor, gae_adv: torch.Tensor, leaders: torch.Tensor, last: torch.Tensor,
                       max_factor: float = 100.0) -> torch.Tensor:
    """The leaders' critic advantages ``critic`` [G, K] rescaled so that their standard deviation over the
    ``leaders`` bool [G, K] equals that of the last deciders' GAE advantages ``gae_adv`` [G, K] over ``last``
    bool [G, K]; the factor is detached and at most ``max_factor``, and ``critic`` comes back unchanged when
    either set has fewer than two members or the leaders' spread is zero.

    Why: with the sequential advantage the leaders of a group learn from Q^m - V^m of a critic whose action
    values differ little (measured on ``close-1b2a-10``: std 0.06-0.25, falling as training goes on) while the
    last decider learns from GAE of the real returns (std 0.5-0.8); with one learning rate and no
    normalisation (which collapses the policy, ``LossConfig.normalise_advantages``) the leader then moves
    5-14 times less per update than its follower. Matching the scale keeps each position's own credit
    (the critic's for the leaders) and gives both positions the same step size."""
    if int(leaders.sum()) < 2 or int(last.sum()) < 2:
        return critic
    spread = critic[leaders].std()
    if not bool(spread > 1e-6):  # a flat critic (float rounding leaves about 1e-8): no direction to scale
        return critic
    factor = (gae_adv[last].std() / spread).clamp(max=max_factor).detach()
    return torch.where(leaders, critic * factor, critic)


def lambda_returns(
    rewards: torch.Tensor,
    next_values: torch.Tensor,
    terminated: torch.Tensor,
    episode_end: torch.Tensor,
    gamma: float,
    lam: float,
) -> torch.Tensor:
    """TD(lambda) targets [T, E]:

    G_t = r_t + gamma (1 - term_t) [ (1 - lam_t) V(s_{t+1}) + lam_t G_{t+1} ],
    lam_t = 0 where the episode ends at t or t = T-1, else lam.
    """
    steps = rewards.shape[0]
    returns = torch.empty_like(rewards, dtype=torch.float32)
    cont = (~terminated.bool()).float()
    chain = (~episode_end.bool()).float()
    following = next_values.float()[-1]
    for t in range(steps - 1, -1, -1):
        lam_t = lam * chain[t] if t < steps - 1 else torch.zeros_like(chain[t])
        blended = (1.0 - lam_t) * next_values[t].float() + lam_t * following
        returns[t] = rewards[t].float() + gamma * cont[t] * blended
        following = returns[t]
    return returns


def n_step_returns(
    rewards: torch.Tensor,
    next_values: torch.Tensor,
    terminated: torch.Tensor,
    episode_end: torch.Tensor,
    gamma: float,
    n: int,
) -> torch.Tensor:
    """n-step targets [T, E]: G_t = sum_{i<h} gamma^i r_{t+i} + gamma^h (1 - term_{t+h-1}) V(s_{t+h}),

    h = min(n, steps to the end of t's episode inclusive, T - t).
    """
    steps = rewards.shape[0]
    returns = torch.zeros_like(rewards, dtype=torch.float32)
    alive = torch.ones_like(rewards, dtype=torch.bool)  # [T, E]: still accumulating the target of row t
    discount = torch.ones_like(rewards, dtype=torch.float32)
    for i in range(min(n, steps)):
        rows = steps - i  # targets t = 0 .. rows-1 read step t + i
        live = alive[:rows].float()
        disc = discount[:rows]
        returns[:rows] += live * disc * rewards[i:].float()
        last = episode_end[i:].bool().clone()
        last[-1] = True  # t + i = T - 1
        if i == n - 1:
            last[:] = True
        stop = live * last.float()
        returns[:rows] += stop * disc * gamma * (~terminated[i:].bool()).float() * next_values[i:].float()
        alive[:rows] &= ~last
        discount[:rows] = disc * gamma
    return returns


def gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    terminated: torch.Tensor,
    truncated: torch.Tensor,
    gamma: float,
    lam: float,
    final_values: torch.Tensor | None = None,
) -> torch.Tensor:
    """Generalised advantage estimates [T, E, ...] (Schulman et al. 2016, as MAPPO and MAT use them).

    rewards [T, E, ...] (a team reward broadcast to every agent works), values [T + 1, E, ...]
    (row T bootstraps the last transition), terminated / truncated bool [T, E], final_values
    [T, E, ...] (read where truncated):

        delta_t = r_t + gamma (1 - term_t) V_{t+1} - V_t,   with V_{t+1} := V(final state) where t is truncated
        A_t     = delta_t + gamma lam (1 - end_t) A_{t+1}

    After a truncation the next row already belongs to a new episode (the worker reset the copy), so
    the value of the state the episode ended in (``TrajectoryBatch.final``) bootstraps it; without
    ``final_values`` the truncated state's own value stands in for it.
    """
    steps = rewards.shape[0]
    extra = (1,) * (rewards.dim() - terminated.dim())
    term = terminated.bool().reshape(*terminated.shape, *extra)
    trunc = truncated.bool().reshape(*truncated.shape, *extra)
    now = values[:-1].float()
    cut_value = now if final_values is None else final_values.float()
    following = torch.where(trunc, cut_value, values[1:].float())
    delta = rewards.float() + gamma * (~term).float() * following - now  # [T, E, ...]
    chain = gamma * lam * (~(term | trunc)).float()
    out = torch.empty_like(delta)
    running = torch.zeros_like(delta[0])
    for t in range(steps - 1, -1, -1):
        running = delta[t] + chain[t] * running
        out[t] = running
    return out
