"""The target networks' values of next states: Q̄_tot at a greedy sequential joint action (no gradients).

Both the on-policy TD(lambda) returns and the critic replay's one-step targets read Q̄_tot(s') of the
target networks, which change only at the end of an update (the Polyak step). So one update needs one
target pass: the next rows of the fresh batch and of every replayed minibatch are gathered into one
:class:`learner.rows.StateRows` (:func:`shared_target_pass`) and decoded together, instead of one small
pass per minibatch (docs/PERFORMANCE.md). ``tests/learner/test_targets.py`` checks it against the
separate passes it replaces.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from learner.networks.critic import group_q, taken_q
from learner.policy import Policy
from learner.precision import Precision, autocast
from learner.rows import StateRows


@torch.no_grad()
def greedy_next_q_tot(
    target: Policy, data: StateRows, rows: np.ndarray, online: Policy | None = None,
    precision: Precision = Precision.FP32,
) -> torch.Tensor:
    """Q̄_tot [len(rows)] (float32) of the target networks at a greedy sequential joint action.

    With ``online`` (double Q-learning, van Hasselt et al. 2016) the online critic picks the joint action
    and the target networks evaluate it; without it the target critic both picks and evaluates (the max,
    whose noise biases the targets upwards)."""
    x = data.inputs(rows)
    with autocast(precision, data.device):
        codes = target.observation_codes(x.obs)
        encoded = target.group_encoder(codes[x.index], x.mask)  # [G, K, d]
        allowed = None if x.obs.allowed is None else x.obs.allowed[x.index]
        if online is None:
            actions, q_all = target.critic.greedy_decode(encoded, x.mask, allowed)
        else:
            online_codes = online.observation_codes(x.obs)
            online_encoded = online.group_encoder(online_codes[x.index], x.mask)
            actions, _ = online.critic.greedy_decode(online_encoded, x.mask, allowed)
            q_all = target.critic(encoded, x.mask, actions)  # [G, K, A], teacher-forced on the online choice
        q_group = group_q(taken_q(q_all.float(), actions), x.mask)
        q_tot = target.mix(q_group, encoded, x.mask, data.tensor(x.gi.group_env), data.entities(x.rows))
    return q_tot.float()


@dataclass(frozen=True)
class TargetRequest:
    """Next-state rows of one batch whose Q̄_tot an update needs."""

    data: StateRows
    """The batch's rows."""
    rows: np.ndarray
    """int64 [R]: the next-state rows to evaluate."""


def shared_target_pass(
    target: Policy, requests: list[TargetRequest], online: Policy | None = None,
    precision: Precision = Precision.FP32,
) -> list[torch.Tensor]:
    """Q̄_tot of every request's rows ([len(request.rows)] each, in order) from one pass of the target networks."""
    joined = StateRows.cat([r.data.select(r.rows) for r in requests])
    q = greedy_next_q_tot(target, joined, np.arange(sum(len(r.rows) for r in requests)), online, precision)
    return list(torch.split(q, [len(r.rows) for r in requests]))
