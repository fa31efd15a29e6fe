"""A moving average (Polyak, EMA) of a policy's weights: the policy that greedy play is evaluated and shipped with.

The rollout workers act with the newest weights, as PPO needs; the evaluation, the best policy kept and the
final ``policy.safetensors`` of a run use

    w_avg <- decay * w_avg + (1 - decay) * w         after every learner update,

on every floating-point tensor of the policy (integer buffers are copied). A greedy, memoryless policy is
brittle to the last update's step (docs/LEARNING.md: "Greedy play"); the average follows the learning
with a lag of about 1 / (1 - decay) updates and removes its update-to-update noise (as the averaged
networks of Polyak & Juditsky 1992, and the EMA policies of recent continuous-control work).
``learner.ema_decay`` = 0 turns it off (evaluation then uses the newest weights).
"""

from __future__ import annotations

import copy
from typing import Any

import torch

from learner.policy import Policy
from learner.weights_io import policy_bytes

__all__ = ["PolicyAverage", "uniform_average"]


class PolicyAverage:
    """The running average of one policy's weights, and a policy that carries it."""

    def __init__(self, policy: Policy, decay: float) -> None:
        if not 0 < decay < 1:
            raise ValueError(f"decay must lie in (0, 1), got {decay}")
        self.decay = decay
        self.averaged = copy.deepcopy(policy).eval()  # the average lives in a policy of its own: act, save
        for parameter in self.averaged.parameters():
            parameter.requires_grad_(False)

    @torch.no_grad()
    def update(self, policy: Policy) -> None:
        """One step of the average towards ``policy``'s current weights."""
        self.averaged.q_epsilon = policy.q_epsilon  # the same acting rule (QMIX/VDN's epsilon-greedy)
        self.averaged.acting_tau = policy.acting_tau  # and the same grouping threshold
        own = self.averaged.state_dict()
        for name, value in policy.state_dict().items():
            target = own[name]
            if target.dtype.is_floating_point:
                target.lerp_(value.detach().to(target.dtype), 1.0 - self.decay)
            else:
                target.copy_(value)

    def weights(self, version: int) -> bytes:
        """The averaged weights as a policy file's bytes, tagged ``version`` (the learner's)."""
        return policy_bytes(self.averaged, version)

    def state_dict(self) -> dict[str, Any]:
        return {name: value.detach().clone() for name, value in self.averaged.state_dict().items()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.averaged.load_state_dict(state)


@torch.no_grad()
def uniform_average(states: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """The uniform average of K policies' weights (state dicts of one architecture): every floating-point tensor
    averaged, integer buffers taken from the last (stochastic weight averaging over checkpoints, Izmailov et al.
    2018, where the EMA above weighs the recent updates most)."""
    if not states:
        raise ValueError("no weights to average")
    names = list(states[-1])
    if any(list(state) != names for state in states):
        raise ValueError("the weights to average are not of one architecture (their tensors differ)")
    out = {}
    for name in names:
        last = states[-1][name]
        if last.dtype.is_floating_point:
            out[name] = torch.stack([state[name].to(torch.float64) for state in states]).mean(0).to(last.dtype)
        else:
            out[name] = last.clone()
    return out
