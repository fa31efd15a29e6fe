"""The world's records <-> ``sosmarl.v1`` environment messages (``env_pb2``), for the environment service.

Every ``*_to_pb`` has its ``*_from_pb``; ``tests/wire/test_env_wire.py`` round-trips each pair. Decoding
checks the shapes and dtypes a remote peer could get wrong (``protos.arrays`` raises ``WireError``); the
values themselves (action range, entities on the floor) are the core's to check. The generic array codec
lives below, in ``protos.arrays``; the policy service's records convert in ``serving.wire``.
"""

from __future__ import annotations


import numpy as np

from env_server.layout import Layout
from env_server.remote_types import BranchCall, CopyCall, EnvInfo, EnvSpec, EnvView, ResetCall, StepCall
from env_server.state import BranchResult, EnvState, GlobalState, Observation, StepResult
from protos.arrays import INTEGER, WireError, array_from_pb, fill_array, fill_fields, optional_array
from protos.sosmarl.v1 import env_pb2


def spec_to_pb(spec: EnvSpec) -> env_pb2.CreateRequest:
    msg = env_pb2.CreateRequest(
        mode=spec.mode, max_steps=spec.max_steps, seed=spec.seed, n_envs=spec.n_envs, map_seed=spec.map_seed,
        obs_boxes=spec.obs_boxes, auto_reset=spec.auto_reset, overrides=list(spec.overrides),
        far_boxes=spec.far_boxes,
    )
    if spec.ascii_map:
        msg.ascii_map = spec.ascii_map
    else:
        msg.scenario = spec.scenario
    return msg


def spec_from_pb(msg: env_pb2.CreateRequest) -> EnvSpec:
    source = msg.WhichOneof("source")
    if source is None:
        raise WireError("CreateRequest needs a scenario name or an ascii_map")
    return EnvSpec(
        scenario=msg.scenario, ascii_map=msg.ascii_map, mode=msg.mode, max_steps=msg.max_steps, seed=msg.seed,
        n_envs=msg.n_envs, map_seed=msg.map_seed, obs_boxes=msg.obs_boxes, auto_reset=msg.auto_reset,
        overrides=tuple(msg.overrides), far_boxes=msg.far_boxes,
    )


def observation_to_pb(obs: Observation) -> env_pb2.Observation:
    msg = env_pb2.Observation()
    _fill_observation(msg, obs)
    return msg


def _fill_observation(msg: env_pb2.Observation, obs: Observation) -> None:
    # 0/1 maps: one bit per cell (the observation is most of every Step reply)
    fill_fields(msg, obs, ("grid", "box_mask"), bits=("grid", "box_mask"))


def observation_from_pb(msg: env_pb2.Observation, e: int | None = None, n: int | None = None) -> Observation:
    grid = array_from_pb(msg.grid, "observation.grid", ("uint8",), (e, n, None, None, None))
    mask = array_from_pb(msg.box_mask, "observation.box_mask", ("bool",), (e, n, None))
    return Observation(grid=grid, box_mask=mask)


def global_state_to_pb(state: GlobalState) -> env_pb2.GlobalState:
    msg = env_pb2.GlobalState()
    _fill_global_state(msg, state)
    return msg


def _fill_global_state(msg: env_pb2.GlobalState, state: GlobalState) -> None:
    fill_fields(msg, state, ("agent_pos", "last_action", "box_pos", "delivered", "potential"))
    msg.height, msg.width = state.height, state.width


def global_state_from_pb(msg: env_pb2.GlobalState) -> GlobalState:
    return GlobalState(
        agent_pos=array_from_pb(msg.agent_pos, "state.agent_pos", ("int16",), (None, None, 2)),
        last_action=array_from_pb(msg.last_action, "state.last_action", ("int8",), (None, None)),
        box_pos=array_from_pb(msg.box_pos, "state.box_pos", ("int16",), (None, None, 2)),
        delivered=array_from_pb(msg.delivered, "state.delivered", ("bool",), (None, None)),
        potential=array_from_pb(msg.potential, "state.potential", ("int32",), (None, None)),
        height=msg.height, width=msg.width,
    )


def view_to_pb(view: EnvView) -> env_pb2.StateReply:
    msg = env_pb2.StateReply()
    _fill_view(msg, view)
    return msg


def _fill_view(msg: env_pb2.StateReply, view: EnvView) -> None:
    _fill_observation(msg.observation, view.observation)
    _fill_global_state(msg.state, view.state)
    fill_array(msg.steps, view.steps)


def view_from_pb(msg: env_pb2.StateReply) -> EnvView:
    return EnvView(
        observation=observation_from_pb(msg.observation), state=global_state_from_pb(msg.state),
        steps=array_from_pb(msg.steps, "steps", ("int32",), (None,)),
    )


def info_to_pb(info: EnvInfo, initial: EnvView) -> env_pb2.CreateReply:
    layout = info.layout
    msg = env_pb2.CreateReply(
        env_id=info.env_id, scenario=info.scenario, mode=info.mode, max_steps=info.max_steps, n_envs=info.n_envs,
        n_agents=layout.n_agents, n_boxes=layout.n_boxes, obs_boxes=info.obs_boxes, auto_reset=info.auto_reset,
        far_boxes=info.far_boxes,
    )
    fill_fields(msg, layout, ("walls", "goals"))
    fill_fields(msg, info, ("potential", "best_push_dir"))
    _fill_view(msg.initial, initial)
    if layout.agents is not None:
        fill_array(msg.fixed_agents, layout.agents)
    if layout.boxes is not None:
        fill_array(msg.fixed_boxes, layout.boxes)
    return msg


def info_from_pb(msg: env_pb2.CreateReply) -> tuple[EnvInfo, EnvView]:
    walls = array_from_pb(msg.walls, "walls", ("bool",), (None, None))
    grid_shape = walls.shape
    layout = Layout(
        walls=walls,
        goals=array_from_pb(msg.goals, "goals", ("int16",), (None, 2)),
        n_agents=msg.n_agents, n_boxes=msg.n_boxes,
        agents=optional_array(msg, "fixed_agents", "fixed_agents", ("int16",), (msg.n_agents, 2)),
        boxes=optional_array(msg, "fixed_boxes", "fixed_boxes", ("int16",), (msg.n_boxes, 2)),
    )
    info = EnvInfo(
        env_id=msg.env_id, scenario=msg.scenario, mode=msg.mode, max_steps=msg.max_steps, n_envs=msg.n_envs,
        obs_boxes=msg.obs_boxes, auto_reset=msg.auto_reset, layout=layout,
        potential=array_from_pb(msg.potential, "potential", ("int32",), grid_shape),
        best_push_dir=array_from_pb(msg.best_push_dir, "best_push_dir", ("int8",), grid_shape),
        far_boxes=msg.far_boxes,
    )
    return info, view_from_pb(msg.initial)


def reset_to_pb(call: ResetCall) -> env_pb2.ResetRequest:
    msg = env_pb2.ResetRequest(env_id=call.env_id)
    if call.seed is not None:
        msg.seed = call.seed
    if call.env_ids is not None:
        fill_array(msg.env_ids, np.asarray(call.env_ids, dtype=np.int64))
    return msg


def reset_from_pb(msg: env_pb2.ResetRequest) -> ResetCall:
    seed = msg.seed if msg.HasField("seed") else None
    return ResetCall(msg.env_id, seed, optional_array(msg, "env_ids", "env_ids", INTEGER, (None,)))


def step_call_to_pb(call: StepCall) -> env_pb2.StepRequest:
    msg = env_pb2.StepRequest(env_id=call.env_id, observe=call.observe)
    fill_array(msg.actions, call.actions)
    return msg


def step_call_from_pb(msg: env_pb2.StepRequest) -> StepCall:
    return StepCall(msg.env_id, array_from_pb(msg.actions, "actions", INTEGER, (None, None)), msg.observe)


_STEP_FIELDS = (("reward", "float32"), ("terminated", "bool"), ("truncated", "bool"), ("success", "bool"),
                ("reach_rate", "float32"), ("steps", "int32"))


def step_result_to_pb(result: StepResult, after: EnvView | None, step_calls: int) -> env_pb2.StepReply:
    msg = env_pb2.StepReply(step_calls=step_calls)
    fill_fields(msg, result, [f for f, _ in _STEP_FIELDS])
    if after is not None:
        _fill_view(msg.after, after)
    return msg


def step_result_from_pb(msg: env_pb2.StepReply) -> tuple[StepResult, EnvView | None, int]:
    result = StepResult(**{f: array_from_pb(getattr(msg, f), f, (dt,), (None,)) for f, dt in _STEP_FIELDS})
    after = view_from_pb(msg.after) if msg.HasField("after") else None
    return result, after, msg.step_calls


def env_ref_to_pb(env_id: str) -> env_pb2.EnvRef:
    return env_pb2.EnvRef(env_id=env_id)


def env_ref_from_pb(msg: env_pb2.EnvRef) -> str:
    return msg.env_id


def env_state_to_pb(state: EnvState) -> env_pb2.EnvState:
    msg = env_pb2.EnvState()
    _fill_env_state(msg, state)
    return msg


def _fill_env_state(msg: env_pb2.EnvState, state: EnvState) -> None:
    fill_fields(msg, state, ("agent_pos", "box_pos", "delivered", "last_action"))
    msg.t = state.t


def env_state_from_pb(msg: env_pb2.EnvState, n: int | None = None, m: int | None = None) -> EnvState:
    """An EnvState; with ``n`` and ``m`` (the environment's agents and boxes) the shapes are checked too."""
    return EnvState(
        agent_pos=array_from_pb(msg.agent_pos, "state.agent_pos", INTEGER, (n, 2)),
        box_pos=array_from_pb(msg.box_pos, "state.box_pos", INTEGER, (m, 2)),
        delivered=array_from_pb(msg.delivered, "state.delivered", ("bool",), (m,)),
        last_action=array_from_pb(msg.last_action, "state.last_action", INTEGER, (n,)),
        t=msg.t,
    )


def copy_call_to_pb(call: CopyCall) -> env_pb2.SnapshotRequest | env_pb2.RestoreRequest:
    if call.state is None:
        return env_pb2.SnapshotRequest(env_id=call.env_id, copy=call.copy)
    msg = env_pb2.RestoreRequest(env_id=call.env_id, copy=call.copy)
    _fill_env_state(msg.state, call.state)
    return msg


def copy_call_from_pb(
    msg: env_pb2.SnapshotRequest | env_pb2.RestoreRequest, n: int | None = None, m: int | None = None
) -> CopyCall:
    state = env_state_from_pb(msg.state, n, m) if isinstance(msg, env_pb2.RestoreRequest) else None
    return CopyCall(msg.env_id, msg.copy, state)


def branch_call_to_pb(call: BranchCall) -> env_pb2.BranchRequest:
    msg = env_pb2.BranchRequest(env_id=call.env_id)
    _fill_env_state(msg.state, call.state)
    fill_array(msg.joint_actions, call.joint_actions)
    return msg


def branch_call_from_pb(msg: env_pb2.BranchRequest, n: int | None = None, m: int | None = None) -> BranchCall:
    return BranchCall(
        msg.env_id, env_state_from_pb(msg.state, n, m),
        array_from_pb(msg.joint_actions, "joint_actions", INTEGER, (None, n)),
    )


def branch_result_to_pb(result: BranchResult) -> env_pb2.BranchReply:
    msg = env_pb2.BranchReply()
    fill_fields(msg, result, ("agent_pos", "box_pos", "delivered", "reward"))
    return msg


def branch_result_from_pb(msg: env_pb2.BranchReply) -> BranchResult:
    return BranchResult(
        agent_pos=array_from_pb(msg.agent_pos, "agent_pos", ("int16",), (None, None, 2)),
        box_pos=array_from_pb(msg.box_pos, "box_pos", ("int16",), (None, None, 2)),
        delivered=array_from_pb(msg.delivered, "delivered", ("bool",), (None, None)),
        reward=array_from_pb(msg.reward, "reward", ("float32",), (None,)),
    )


def empty_pb() -> env_pb2.Empty:
    return env_pb2.Empty()


ENV_SERVICE_NAME: str = env_pb2.DESCRIPTOR.services_by_name["EnvService"].full_name
"""``sosmarl.v1.EnvService``: the name health checks and reflection know the environment service by."""
