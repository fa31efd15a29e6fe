"""The policy a server acts with now: one loaded version, and the holder that swaps versions between calls.

Calls are served one at a time per policy (a lock): the decision of one call samples from the policy's
own generator, and a swap (``serving.updaters``) never lands in the middle of one.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from learner.config import to_dict
from learner.policy import Policy
from serving import wire
from serving.types import ActInput, ActOutput, PolicyInfo


Loader = Callable[[Path], tuple[Policy, int]]
"""Reads one weights file (policy .safetensors or learner checkpoint .pt) into a policy and its version."""


@dataclass(frozen=True)
class ServedPolicy:
    """One loaded version."""

    policy: Policy
    """The networks (eval mode)."""
    version: int
    """Its policy version."""
    source: str
    """The file it came from."""


def describe(served: ServedPolicy) -> PolicyInfo:
    """What GetConfig reports."""
    policy = served.policy
    x = policy.model_config.obs_boxes
    return PolicyInfo(
        policy_version=served.version, model_config_json=json.dumps(to_dict(policy.model_config)),
        grouping_config_json=json.dumps(to_dict(policy.grouping_config)), source=served.source, obs_boxes=x,
        channels=3 + 2 * x, hidden_size=int(policy.hidden_size),
    )


class TooManyAgents(RuntimeError):
    """A request for more agents than the server decides for in one call."""


class PolicyHolder:
    """The version now served; ``act`` and ``swap`` exclude each other."""

    def __init__(self, served: ServedPolicy, max_agents: int = 20_000) -> None:
        served.policy.eval()
        self._served = served
        self._lock = threading.Lock()
        self.max_agents = max_agents  # E x N of one request: bounds the memory and time of one decision

    @property
    def current(self) -> ServedPolicy:
        return self._served

    def swap(self, served: ServedPolicy) -> None:
        served.policy.eval()
        with self._lock:
            self._served = served

    def act(self, request: Any) -> ActOutput:
        """Decode (checked against the served policy's sizes), decide, and tag with the version used."""
        with self._lock:
            served = self._served
            info = describe(served)
            call: ActInput = wire.act_input_from_pb(request, info.channels, info.obs_boxes, info.hidden_size)
            agents = call.agent_pos.shape[0] * call.agent_pos.shape[1]
            if agents > self.max_agents:
                raise TooManyAgents(f"{agents} agents in one request; this server decides for at most "
                                    f"{self.max_agents} at once")
            out = served.policy.act(call.grid, call.box_mask, call.agent_pos, call.hidden, greedy=call.greedy,
                                    with_values=False)
        return ActOutput(actions=out.actions.astype(np.int64), groups=out.groups, hidden=out.hidden,
                         policy_version=served.version)
