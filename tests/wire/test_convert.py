"""Every domain record survives the trip to its message and back; malformed messages are named WireErrors."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from env_server.core import BoxPushCore
from env_server.remote_types import BranchCall, CopyCall, EnvInfo, EnvSpec, EnvView, ResetCall, StepCall
from env_server.scenarios import build_layout, get_scenario
from learner.grouping import GroupAssignment
from learner.serving_types import ActInput, ActOutput, PolicyInfo
from protos import convert


def _same(a: object, b: object) -> None:
    """Field by field equality of (nested) records, arrays compared with their dtype."""
    assert type(a) is type(b)
    if isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b)
        assert b.flags.writeable
    elif dataclasses.is_dataclass(a):
        for f in dataclasses.fields(a):
            _same(getattr(a, f.name), getattr(b, f.name))
    elif isinstance(a, tuple):
        assert len(a) == len(b)  # type: ignore[arg-type]
        for x, y in zip(a, b):  # type: ignore[call-overload]
            _same(x, y)
    else:
        assert a == b


@pytest.fixture(scope="module")
def core() -> BoxPushCore:
    scenario = get_scenario("close-2b4a-30")
    core = BoxPushCore(build_layout(scenario, 0), n_envs=3, max_steps=20, seed=4)
    core.step(np.random.default_rng(0).integers(0, 5, (3, 4)))
    return core


def _view(core: BoxPushCore) -> EnvView:
    return EnvView(core.observe(), core.state(), core.steps)


@pytest.mark.parametrize("dtype", convert.DTYPES)
def test_arrays_of_every_dtype(dtype: str) -> None:
    arr = (np.arange(24).reshape(2, 3, 4) % 2).astype(dtype)
    _same(arr, convert.array_from_pb(convert.array_to_pb(arr), "x", (dtype,), (2, 3, None)))
    scalar = np.asarray(3, dtype=dtype)
    _same(scalar, convert.array_from_pb(convert.array_to_pb(scalar), "x", (dtype,), ()))


@pytest.mark.parametrize("dtype", ["uint8", "bool"])
def test_zero_one_arrays_travel_as_bits(dtype: str) -> None:
    arr = (np.random.default_rng(0).random((3, 5, 7)) < 0.3).astype(dtype)  # 105 elements: not a multiple of 8
    msg = convert.array_to_pb(arr, bits=True)
    assert msg.bits and len(msg.data) == 14
    _same(arr, convert.array_from_pb(msg, "x", (dtype,), (3, 5, 7)))
    msg.data = msg.data[:-1]
    with pytest.raises(convert.WireError, match="13 bytes do not hold"):
        convert.array_from_pb(msg, "x", (dtype,), (3, 5, 7))
    with pytest.raises(convert.WireError, match="as bits"):
        convert.array_to_pb(np.zeros(3, np.int16), bits=True)


def test_views_big_endian_and_strided_arrays_go_as_plain_c_order() -> None:
    arr = np.arange(12, dtype=">i4").reshape(3, 4)[:, ::2]
    back = convert.array_from_pb(convert.array_to_pb(arr), "x", ("int32",), (3, 2))
    assert back.dtype == np.dtype("int32") and np.array_equal(back, arr)


def test_env_records_round_trip(core: BoxPushCore) -> None:
    spec = EnvSpec(scenario="close-2b4a-30", mode="normal", max_steps=9, seed=3, n_envs=2, map_seed=1,
                   obs_boxes=2, auto_reset=True, overrides=("n_agents=6",))
    _same(spec, convert.spec_from_pb(convert.spec_to_pb(spec)))
    ascii_spec = EnvSpec(ascii_map="####\n#AG#\n####\n")
    _same(ascii_spec, convert.spec_from_pb(convert.spec_to_pb(ascii_spec)))
    view = _view(core)
    _same(view, convert.view_from_pb(convert.view_to_pb(view)))
    info = EnvInfo("abc", "close-2b4a-30", "close", 20, 3, 3, False, core.layout, core.potential, core.best_push_dir)
    back_info, back_view = convert.info_from_pb(convert.info_to_pb(info, view))
    _same(view, back_view)
    for name in ("env_id", "scenario", "mode", "max_steps", "n_envs", "obs_boxes", "auto_reset"):
        assert getattr(back_info, name) == getattr(info, name)
    for name in ("walls", "goals"):
        _same(getattr(info.layout, name), getattr(back_info.layout, name).copy())
    assert back_info.layout.agents is None and back_info.layout.boxes is None
    _same(core.potential.copy(), back_info.potential)
    state = core.snapshot(1)
    _same(state, convert.env_state_from_pb(convert.env_state_to_pb(state), 4, 2))
    for call in (ResetCall("e", 5, np.array([0, 2])), ResetCall("e")):
        _same(call, convert.reset_from_pb(convert.reset_to_pb(call)))
    step = StepCall("e", np.zeros((3, 4), np.int8), observe=False)
    _same(step, convert.step_call_from_pb(convert.step_call_to_pb(step)))
    for copy_call in (CopyCall("e", 2), CopyCall("e", 1, state)):
        _same(copy_call, convert.copy_call_from_pb(convert.copy_call_to_pb(copy_call)))
    branch = BranchCall("e", state, np.ones((5, 4), np.int8))
    _same(branch, convert.branch_call_from_pb(convert.branch_call_to_pb(branch)))
    result = core.step(np.zeros((3, 4), np.int8))
    for after in (None, _view(core)):
        back = convert.step_result_from_pb(convert.step_result_to_pb(result, after, 7))
        _same((result, after, 7), back)
    branched = core.branch(state, np.random.default_rng(1).integers(0, 5, (6, 4)))
    _same(branched, convert.branch_result_from_pb(convert.branch_result_to_pb(branched)))
    assert convert.env_ref_from_pb(convert.env_ref_to_pb("id-1")) == "id-1"


def test_policy_records_round_trip() -> None:
    rng = np.random.default_rng(0)
    request = ActInput(grid=rng.integers(0, 2, (2, 3, 9, 11, 11)).astype(np.uint8),
                       box_mask=rng.random((2, 3, 3)) < 0.5, agent_pos=rng.integers(0, 30, (2, 3, 2)),
                       hidden=rng.random((2, 3, 8)).astype(np.float32), greedy=True)
    _same(request, convert.act_input_from_pb(convert.act_input_to_pb(request), 9, 3, 8))
    fresh = dataclasses.replace(request, hidden=None, greedy=False)
    _same(fresh, convert.act_input_from_pb(convert.act_input_to_pb(fresh)))
    groups = GroupAssignment(group_id=np.array([[0, 0, 1]]), order=np.array([[1, 0, 0]]),
                             sigma=np.array([[0.1, 0.9, 0.5]], np.float32))
    out = ActOutput(actions=np.array([[1, 2, 3]]), groups=groups, hidden=np.zeros((1, 3, 8), np.float32),
                    policy_version=12)
    _same(out, convert.act_output_from_pb(convert.act_output_to_pb(out)))
    info = PolicyInfo(4, '{"a": 1}', '{"mode": "auto"}', "p.safetensors", 3, 9, 32)
    _same(info, convert.policy_info_from_pb(convert.policy_info_to_pb(info)))


def test_malformed_arrays_are_named() -> None:
    msg = convert.array_to_pb(np.zeros((2, 3), np.int8))
    with pytest.raises(convert.WireError, match="actions: dtype must be"):
        convert.array_from_pb(msg, "actions", ("float32",), (2, 3))
    with pytest.raises(convert.WireError, match=r"actions: shape must be \[\*, 4\]"):
        convert.array_from_pb(msg, "actions", ("int8",), (None, 4))
    msg.data = msg.data[:-1]
    with pytest.raises(convert.WireError, match="5 bytes do not hold"):
        convert.array_from_pb(msg, "actions", ("int8",), (2, 3))
    with pytest.raises(convert.WireError, match="cannot be sent"):
        convert.array_to_pb(np.zeros(2, np.complex64))
    empty = convert.spec_to_pb(EnvSpec())
    empty.ClearField("scenario")
    with pytest.raises(convert.WireError, match="scenario name or an ascii_map"):
        convert.spec_from_pb(empty)
    request = convert.act_input_to_pb(ActInput(np.zeros((1, 2, 7, 11, 11), np.uint8), np.zeros((1, 2, 2), bool),
                                               np.zeros((1, 2, 2), np.int64)))
    with pytest.raises(convert.WireError, match=r"grid: shape must be \[1, 2, 9, 11, 11\]"):
        convert.act_input_from_pb(request, 9, 3, 8)
