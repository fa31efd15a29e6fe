"""The policy service's records <-> ``sosmarl.v1`` policy messages (``policy_pb2``).

Every ``*_to_pb`` has its ``*_from_pb``; ``tests/wire/test_policy_wire.py`` round-trips each pair. Decoding
checks shapes and dtypes against the served policy's sizes where they are given (``protos.arrays`` raises
``WireError``). The generic array codec lives below, in ``protos.arrays``.
"""

from __future__ import annotations

import numpy as np

from learner.grouping import GroupAssignment
from protos.arrays import INTEGER, array_from_pb, fill_array, fill_fields, optional_array
from protos.sosmarl.v1 import policy_pb2
from serving.types import ActInput, ActOutput, PolicyInfo


def act_input_to_pb(request: ActInput) -> policy_pb2.ActRequest:
    msg = policy_pb2.ActRequest(greedy=request.greedy)
    fill_fields(msg, request, ("grid", "box_mask", "agent_pos"), bits=("grid", "box_mask"))
    if request.hidden is not None:
        fill_array(msg.hidden, request.hidden)
    return msg


def act_input_from_pb(msg: policy_pb2.ActRequest, channels: int | None = None, x: int | None = None,
                      hidden_size: int | None = None) -> ActInput:
    """An ActInput; ``channels``, ``x``, ``hidden_size`` (the served policy's) are checked when given."""
    pos = array_from_pb(msg.agent_pos, "agent_pos", INTEGER, (None, None, 2))
    e, n = pos.shape[:2]
    return ActInput(
        grid=array_from_pb(msg.grid, "grid", ("uint8",), (e, n, channels, 11, 11)),
        box_mask=array_from_pb(msg.box_mask, "box_mask", ("bool",), (e, n, x)),
        agent_pos=pos.astype(np.int64),
        hidden=optional_array(msg, "hidden", "hidden", ("float32",), (e, n, hidden_size)),
        greedy=msg.greedy,
    )


def act_output_to_pb(out: ActOutput) -> policy_pb2.ActReply:
    msg = policy_pb2.ActReply(policy_version=out.policy_version)
    fill_fields(msg, out, ("actions", "hidden"))
    fill_fields(msg, out.groups, ("group_id", "order", "sigma"))
    return msg


def act_output_from_pb(msg: policy_pb2.ActReply) -> ActOutput:
    actions = array_from_pb(msg.actions, "actions", ("int64",), (None, None))
    e, n = actions.shape
    groups = GroupAssignment(
        group_id=array_from_pb(msg.group_id, "group_id", ("int64",), (e, n)),
        order=array_from_pb(msg.order, "order", ("int64",), (e, n)),
        sigma=array_from_pb(msg.sigma, "sigma", ("float32",), (e, n)),
    )
    hidden = array_from_pb(msg.hidden, "hidden", ("float32",), (e, n, None))
    return ActOutput(actions=actions, groups=groups, hidden=hidden, policy_version=msg.policy_version)


def policy_info_to_pb(info: PolicyInfo) -> policy_pb2.PolicyConfig:
    return policy_pb2.PolicyConfig(
        policy_version=info.policy_version, model_config_json=info.model_config_json,
        grouping_config_json=info.grouping_config_json, source=info.source, obs_boxes=info.obs_boxes,
        channels=info.channels, hidden_size=info.hidden_size,
    )


def policy_info_from_pb(msg: policy_pb2.PolicyConfig) -> PolicyInfo:
    return PolicyInfo(
        policy_version=msg.policy_version, model_config_json=msg.model_config_json,
        grouping_config_json=msg.grouping_config_json, source=msg.source, obs_boxes=msg.obs_boxes,
        channels=msg.channels, hidden_size=msg.hidden_size,
    )


def config_request_pb() -> policy_pb2.GetConfigRequest:
    return policy_pb2.GetConfigRequest()


POLICY_SERVICE_NAME: str = policy_pb2.DESCRIPTOR.services_by_name["PolicyService"].full_name
"""``sosmarl.v1.PolicyService``."""
