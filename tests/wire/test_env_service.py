"""The environment service over real loopback gRPC: a remote env is the in-process core, bad input gets its code."""

from __future__ import annotations

import grpc
import numpy as np
import pytest

from env_server import wire
from env_server.client import EnvClient, RemoteEnvError, spec_for_scenario
from env_server.core import BoxPushCore
from env_server.grpc_server import EnvServer
from env_server.hosting import EnvRegistry, HostingConfig, UnknownEnvironment
from env_server.remote_types import EnvSpec, StepCall
from env_server.scenarios import apply_overrides, build_layout, get_scenario
from env_server.state import EnvState
from protos.sosmarl.v1 import env_pb2_grpc
from protos.transport import ClientAuth, TransportConfig, check_health, open_channel
from tests.waiting import wait_until
from tests.wire.wire_helpers import SMALL_MAP, TLS_CERT, TLS_KEY

SCENARIO = "close-2b4a-30"


def _local(n_envs: int, seed: int, auto_reset: bool) -> BoxPushCore:
    scenario = get_scenario(SCENARIO)
    return BoxPushCore(build_layout(scenario, 2), n_envs=n_envs, mode=scenario.mode, max_steps=scenario.max_steps,
                       seed=seed, auto_reset=auto_reset)


def _equal_records(a: object, b: object) -> None:
    for name, value in vars(a).items():
        other = getattr(b, name)
        assert np.array_equal(value, other) if isinstance(value, np.ndarray) else value == other, name


def _code(excinfo: pytest.ExceptionInfo[RemoteEnvError]) -> str:
    return excinfo.value.code


def test_remote_env_steps_exactly_like_the_in_process_core(target: str) -> None:
    local = _local(3, seed=5, auto_reset=True)
    with EnvClient(target, EnvSpec(scenario=SCENARIO, n_envs=3, seed=5, map_seed=2, auto_reset=True)) as remote:
        assert remote.layout.walls.tolist() == local.layout.walls.tolist()
        assert np.array_equal(remote.potential, local.potential)
        assert np.array_equal(remote.best_push_dir, local.best_push_dir)
        assert (remote.n_envs, remote.n_agents, remote.n_boxes, remote.n_channels) == (3, 4, 2, 9)
        assert (remote.max_steps, remote.mode, remote.auto_reset) == (local.max_steps, local.mode, True)
        rng = np.random.default_rng(0)
        for t in range(40):
            actions = rng.integers(0, 5, (3, 4))
            _equal_records(local.step(actions), remote.step(actions))
            _equal_records(local.observe(), remote.observe())
            _equal_records(local.state(), remote.state())
            assert np.array_equal(local.steps, remote.steps)
            if t == 20:
                local.reset(env_ids=[1])
                remote.reset(env_ids=[1])
        # a second read before the next step gets equal copies, not the same arrays
        first, second = remote.observe(), remote.observe()
        assert first.grid is not second.grid and np.array_equal(first.grid, second.grid)
        local.reset(seed=9)
        remote.reset(seed=9)
        _equal_records(local.state(), remote.state())
        state = remote.snapshot(2)
        _equal_records(local.snapshot(2), state)
        joint = rng.integers(0, 5, (16, 4))
        _equal_records(local.branch(state, joint), remote.branch(state, joint))
        local.restore(0, state)
        remote.restore(0, state)
        _equal_records(local.state(), remote.state())
        _equal_records(local.observe(), remote.observe())
        assert remote.step_calls == 40


def test_a_remote_env_writes_the_far_box_observation_as_the_core_does(target: str) -> None:
    scenario = get_scenario(SCENARIO)
    local = BoxPushCore(build_layout(scenario, 2), n_envs=2, mode=scenario.mode, max_steps=scenario.max_steps,
                        seed=5, far_boxes=True)
    window_only = BoxPushCore(build_layout(scenario, 2), n_envs=2, mode=scenario.mode, max_steps=scenario.max_steps,
                              seed=5)
    # 30x30: most agents see no box in their window, so the far slots differ from the window-only observation
    assert local.observe().box_mask.sum() > window_only.observe().box_mask.sum()
    with EnvClient(target, spec_for_scenario(scenario, n_envs=2, seed=5, map_seed=2, far_boxes=True)) as remote:
        assert remote.far_boxes
        _equal_records(local.observe(), remote.observe())
        actions = np.random.default_rng(1).integers(0, 5, (2, 4))
        _equal_records(local.step(actions), remote.step(actions))
        _equal_records(local.observe(), remote.observe())


def test_scenario_overrides_and_ascii_maps_are_rebuilt_remotely(target: str) -> None:
    scenario = apply_overrides(get_scenario(SCENARIO), ["max_steps=17", "n_agents=6"])
    with EnvClient(target, spec_for_scenario(scenario, seed=1)) as remote:
        assert (remote.n_agents, remote.max_steps) == (6, 17)
        assert remote.info.scenario.startswith(SCENARIO)
    with EnvClient(target, EnvSpec(ascii_map=SMALL_MAP, mode="normal", max_steps=12)) as remote:
        assert (remote.n_agents, remote.n_boxes, str(remote.mode.value), remote.max_steps) == (2, 1, "normal", 12)
        assert remote.layout.agents is not None and remote.layout.agents.tolist() == [[1, 1], [6, 2]]


def test_bad_input_gets_its_status_code_and_the_server_keeps_serving(target: str) -> None:
    healthy = EnvClient(target, EnvSpec(ascii_map=SMALL_MAP, n_envs=2))
    bad_creates = [
        (EnvSpec(scenario="close-2b4a-31"), "did you mean"),
        (EnvSpec(ascii_map="#####\n#A.B#\n#####"), "2x2 block"),
        (EnvSpec(ascii_map=SMALL_MAP, overrides=("ascii_map=/etc/passwd",)), "not allowed over the wire"),
        (EnvSpec(scenario=SCENARIO, overrides=("colour=red",)), "unknown scenario setting"),
        (EnvSpec(scenario=SCENARIO, mode="loose"), "mode must be one of"),
        (EnvSpec(scenario=SCENARIO, n_envs=0), "n_envs must be >= 1"),
    ]
    for spec, message in bad_creates:
        with pytest.raises(RemoteEnvError, match=message) as err:
            EnvClient(target, spec)
        assert _code(err) == "INVALID_ARGUMENT"
    for actions, message in ((np.zeros((2, 3), np.int8), "shape"), (np.full((2, 2), 5), "out of range"),
                             (np.full((2, 2), 256), "out of range"), (np.zeros((2, 2), np.float32), "dtype")):
        with pytest.raises(RemoteEnvError, match=message) as err:
            healthy.step(actions)
        assert _code(err) == "INVALID_ARGUMENT"
        healthy.step_calls = 0  # a refused step is not counted by the server either
    state = healthy.snapshot(0)
    on_top = EnvState(np.array([[2, 3], [2, 3]], np.int16), state.box_pos, state.delivered, state.last_action, 0)
    for call in (lambda: healthy.restore(1, on_top), lambda: healthy.branch(on_top, np.zeros((2, 2), np.int8))):
        with pytest.raises(RemoteEnvError, match="off the floor or overlaps") as err:
            call()
        assert _code(err) == "FAILED_PRECONDITION"
    wrong_size = EnvState(state.agent_pos[:1], state.box_pos, state.delivered, state.last_action[:1], 0)
    for call in (lambda: healthy.restore(1, wrong_size), lambda: healthy.restore(7, state),
                 lambda: healthy.snapshot(-1), lambda: healthy.branch(state, np.full((2, 2), 9, np.int8))):
        with pytest.raises(RemoteEnvError) as err:
            call()
        assert _code(err) == "INVALID_ARGUMENT"
    # the copies are unharmed by the refused calls and keep stepping
    assert np.array_equal(healthy.snapshot(0).agent_pos, state.agent_pos)
    assert healthy.step(np.zeros((2, 2), np.int8)).steps.tolist() == [1, 1]
    healthy.close()


def test_unknown_ids_bounds_and_oversized_requests(target: str, env_server: EnvServer) -> None:
    client = EnvClient(target, EnvSpec(ascii_map=SMALL_MAP))
    env_server.registry.close(client.env_id)  # closed behind the client's back (by another client, or reaped)
    for call in (lambda: client.step(np.zeros((1, 2), np.int8)), client.state, lambda: client.snapshot(0)):
        with pytest.raises(RemoteEnvError, match="no environment") as err:
            call()
        assert _code(err) == "NOT_FOUND"
    client.close()
    kept = [EnvClient(target, EnvSpec(ascii_map=SMALL_MAP)) for _ in range(4)]  # the server's maximum
    with pytest.raises(RemoteEnvError, match="maximum of 4 environments") as err:
        EnvClient(target, EnvSpec(ascii_map=SMALL_MAP))
    assert _code(err) == "RESOURCE_EXHAUSTED"
    kept.pop().close()
    with pytest.raises(RemoteEnvError, match="agent slots") as err:
        EnvClient(target, EnvSpec(ascii_map=SMALL_MAP, n_envs=2600))  # 5200 > 5000 slots
    assert _code(err) == "RESOURCE_EXHAUSTED"
    # a request over the server's 1 MiB limit is refused by gRPC itself; the channel stays usable
    with open_channel(target, max_message_bytes=8 << 20) as channel:
        stub = env_pb2_grpc.EnvServiceStub(channel)
        huge = wire.step_call_to_pb(StepCall(kept[0].env_id, np.zeros((1, 2 << 20), np.int8)))
        with pytest.raises(grpc.RpcError) as rpc_err:
            stub.Step(huge, timeout=10)
        assert rpc_err.value.code() is grpc.StatusCode.RESOURCE_EXHAUSTED
        # bytes that are no StepRequest at all: the request is malformed, not the server broken
        raw = channel.unary_unary("/sosmarl.v1.EnvService/Step")
        with pytest.raises(grpc.RpcError) as rpc_err:
            raw(b"\xff\xff\xff\xff", timeout=10)
        assert rpc_err.value.code() is grpc.StatusCode.INVALID_ARGUMENT
        assert "not a valid message" in (rpc_err.value.details() or "")
    assert kept[0].step(np.zeros((1, 2), np.int8)).steps.tolist() == [1]
    for k in kept:
        k.close()


def test_health_and_reflection(target: str) -> None:
    from grpc_reflection.v1alpha.proto_reflection_descriptor_database import ProtoReflectionDescriptorDatabase

    with open_channel(target) as channel:
        assert check_health(channel) == "SERVING"
        assert check_health(channel, wire.ENV_SERVICE_NAME) == "SERVING"
        services = set(ProtoReflectionDescriptorDatabase(channel).get_services())
        assert {"sosmarl.v1.EnvService", "grpc.health.v1.Health"} <= services
        described = ProtoReflectionDescriptorDatabase(channel).FindFileContainingSymbol("sosmarl.v1.EnvService")
        assert [m.name for m in described.service[0].method][:3] == ["Create", "Reset", "Step"]


def test_idle_environments_are_reaped() -> None:
    now = [0.0]
    registry = EnvRegistry(HostingConfig(idle_timeout_s=10), clock=lambda: now[0])
    busy, _ = registry.create(EnvSpec(ascii_map=SMALL_MAP))
    idle, _ = registry.create(EnvSpec(ascii_map=SMALL_MAP))
    now[0] = 8.0
    with registry.use(busy.env_id):
        pass
    now[0] = 12.0
    assert registry.reap() == 1 and len(registry) == 1
    with pytest.raises(UnknownEnvironment):
        with registry.use(idle.env_id):
            pass
    # and the server's own reaper thread does it on a real clock
    server = EnvServer(TransportConfig(), HostingConfig(idle_timeout_s=0.2))
    try:
        client = EnvClient(f"127.0.0.1:{server.port}", EnvSpec(ascii_map=SMALL_MAP))
        wait_until(lambda: len(server.registry) == 0, 10.0, 0.05, what="the idle environment reaped")
        with pytest.raises(RemoteEnvError) as err:
            client.step(np.zeros((1, 2), np.int8))
        assert _code(err) == "NOT_FOUND"
        client.close()  # NOT_FOUND on close of a reaped env is not an error
    finally:
        server.stop(0)


def test_shared_token_and_tls() -> None:
    token = "s3cret-token"
    server = EnvServer(TransportConfig(token=token, tls_cert=str(TLS_CERT), tls_key=str(TLS_KEY)), HostingConfig())
    target = f"localhost:{server.port}"
    try:
        tls = ClientAuth(tls_ca=str(TLS_CERT))
        for auth in (tls, ClientAuth(token="guess", tls_ca=str(TLS_CERT))):
            with pytest.raises(RemoteEnvError, match="missing or wrong token") as err:
                EnvClient(target, EnvSpec(ascii_map=SMALL_MAP), auth=auth)
            assert _code(err) == "UNAUTHENTICATED"
        with open_channel(target, tls) as channel:
            assert check_health(channel) == "SERVING"  # health needs no token (probes carry none)
        with EnvClient(target, EnvSpec(ascii_map=SMALL_MAP), auth=ClientAuth(token=token, tls_ca=str(TLS_CERT))) as ok:
            assert ok.step(np.zeros((1, 2), np.int8)).steps.tolist() == [1]
        with pytest.raises(RemoteEnvError) as err:  # plaintext to a TLS port never gets through
            EnvClient(target, EnvSpec(ascii_map=SMALL_MAP), auth=ClientAuth(token=token), timeout=5)
        assert _code(err) in ("UNAVAILABLE", "DEADLINE_EXCEEDED")
    finally:
        server.stop(0)
