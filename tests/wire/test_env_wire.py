"""env_server.wire: every record of the world survives the trip to its message and back; malformed messages are
named WireErrors."""

from __future__ import annotations

import numpy as np
import pytest

from env_server import wire
from env_server.core import BoxPushCore
from env_server.remote_types import BranchCall, CopyCall, EnvInfo, EnvSpec, EnvView, ResetCall, StepCall
from env_server.scenarios import build_layout, get_scenario
from protos.arrays import WireError
from tests.wire.records import same


@pytest.fixture(scope="module")
def core() -> BoxPushCore:
    scenario = get_scenario("close-2b4a-30")
    core = BoxPushCore(build_layout(scenario, 0), n_envs=3, max_steps=20, seed=4)
    core.step(np.random.default_rng(0).integers(0, 5, (3, 4)))
    return core


def _view(core: BoxPushCore) -> EnvView:
    return EnvView(core.observe(), core.state(), core.steps)


def test_env_records_round_trip(core: BoxPushCore) -> None:
    spec = EnvSpec(scenario="close-2b4a-30", mode="normal", max_steps=9, seed=3, n_envs=2, map_seed=1,
                   obs_boxes=2, auto_reset=True, overrides=("n_agents=6",), far_boxes=True)
    same(spec, wire.spec_from_pb(wire.spec_to_pb(spec)))
    ascii_spec = EnvSpec(ascii_map="####\n#AG#\n####\n")
    same(ascii_spec, wire.spec_from_pb(wire.spec_to_pb(ascii_spec)))
    view = _view(core)
    same(view, wire.view_from_pb(wire.view_to_pb(view)))
    info = EnvInfo("abc", "close-2b4a-30", "close", 20, 3, 3, False, core.layout, core.potential, core.best_push_dir,
                   far_boxes=True)
    back_info, back_view = wire.info_from_pb(wire.info_to_pb(info, view))
    same(view, back_view)
    for name in ("env_id", "scenario", "mode", "max_steps", "n_envs", "obs_boxes", "auto_reset", "far_boxes"):
        assert getattr(back_info, name) == getattr(info, name)
    for name in ("walls", "goals"):
        same(getattr(info.layout, name), getattr(back_info.layout, name).copy())
    assert back_info.layout.agents is None and back_info.layout.boxes is None
    same(core.potential.copy(), back_info.potential)
    state = core.snapshot(1)
    same(state, wire.env_state_from_pb(wire.env_state_to_pb(state), 4, 2))
    for call in (ResetCall("e", 5, np.array([0, 2])), ResetCall("e")):
        same(call, wire.reset_from_pb(wire.reset_to_pb(call)))
    step = StepCall("e", np.zeros((3, 4), np.int8), observe=False)
    same(step, wire.step_call_from_pb(wire.step_call_to_pb(step)))
    for copy_call in (CopyCall("e", 2), CopyCall("e", 1, state)):
        same(copy_call, wire.copy_call_from_pb(wire.copy_call_to_pb(copy_call)))
    branch = BranchCall("e", state, np.ones((5, 4), np.int8))
    same(branch, wire.branch_call_from_pb(wire.branch_call_to_pb(branch)))
    result = core.step(np.zeros((3, 4), np.int8))
    for after in (None, _view(core)):
        back = wire.step_result_from_pb(wire.step_result_to_pb(result, after, 7))
        same((result, after, 7), back)
    branched = core.branch(state, np.random.default_rng(1).integers(0, 5, (6, 4)))
    same(branched, wire.branch_result_from_pb(wire.branch_result_to_pb(branched)))
    assert wire.env_ref_from_pb(wire.env_ref_to_pb("id-1")) == "id-1"


def test_a_create_request_without_a_source_is_named() -> None:
    empty = wire.spec_to_pb(EnvSpec())
    empty.ClearField("scenario")
    with pytest.raises(WireError, match="scenario name or an ascii_map"):
        wire.spec_from_pb(empty)
