"""serving.wire: every record of the policy service survives the trip to its message and back; a request of other
sizes than the served policy's is a named WireError."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from learner.grouping import GroupAssignment
from protos.arrays import WireError
from serving import wire
from serving.types import ActInput, ActOutput, PolicyInfo
from tests.wire.records import same


def test_policy_records_round_trip() -> None:
    rng = np.random.default_rng(0)
    request = ActInput(grid=rng.integers(0, 2, (2, 3, 9, 11, 11)).astype(np.uint8),
                       box_mask=rng.random((2, 3, 3)) < 0.5, agent_pos=rng.integers(0, 30, (2, 3, 2)),
                       hidden=rng.random((2, 3, 8)).astype(np.float32), greedy=True)
    same(request, wire.act_input_from_pb(wire.act_input_to_pb(request), 9, 3, 8))
    fresh = dataclasses.replace(request, hidden=None, greedy=False)
    same(fresh, wire.act_input_from_pb(wire.act_input_to_pb(fresh)))
    groups = GroupAssignment(group_id=np.array([[0, 0, 1]]), order=np.array([[1, 0, 0]]),
                             sigma=np.array([[0.1, 0.9, 0.5]], np.float32))
    out = ActOutput(actions=np.array([[1, 2, 3]]), groups=groups, hidden=np.zeros((1, 3, 8), np.float32),
                    policy_version=12)
    same(out, wire.act_output_from_pb(wire.act_output_to_pb(out)))
    info = PolicyInfo(4, '{"a": 1}', '{"mode": "auto"}', "p.safetensors", 3, 9, 32)
    same(info, wire.policy_info_from_pb(wire.policy_info_to_pb(info)))


def test_an_act_request_of_other_sizes_is_named() -> None:
    request = wire.act_input_to_pb(ActInput(np.zeros((1, 2, 7, 11, 11), np.uint8), np.zeros((1, 2, 2), bool),
                                            np.zeros((1, 2, 2), np.int64)))
    with pytest.raises(WireError, match=r"grid: shape must be \[1, 2, 9, 11, 11\]"):
        wire.act_input_from_pb(request, 9, 3, 8)
