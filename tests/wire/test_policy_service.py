"""The policy service over loopback gRPC: the same decisions as the in-process policy, new versions without restart."""

from __future__ import annotations

import json
import time
from pathlib import Path

import grpc
import numpy as np
import pytest
import torch

from env_server.core import BoxPushCore
from env_server.scenarios import build_layout, get_scenario
from learner.config import GroupingConfig, GroupingMode, ModelConfig, to_dict
from learner.policy import Policy
from learner.weights_io import save_policy
from protos.transport import ClientAuth, TransportConfig
from serving.client import PolicyClient
from serving.holder import ServedPolicy
from serving.server import PolicyServer
from serving.types import ActInput
from tests.waiting import wait_until
from sosmarl.commands.serve_policy_cmd import load_versioned

TINY = ModelConfig(embed_dim=16, num_heads=2, env_cnn_channels=(4, 8), box_cnn_channels=(4, 8), state_dim=16,
                   mixer_hidden=8, scoring_hidden=8)
GROUPING = GroupingConfig(mode=GroupingMode.AUTO)


def _policy(seed: int) -> Policy:
    torch.manual_seed(seed)
    return Policy(TINY, GROUPING, seed=0).eval()


def _batch(n_envs: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    core = BoxPushCore(build_layout(get_scenario("close-4b8a-30"), 0), n_envs=n_envs, seed=1)
    obs = core.observe()
    return obs.grid, obs.box_mask, core.state().agent_pos


def _wait_for_version(client: PolicyClient, version: int) -> None:
    wait_until(lambda: client.config().policy_version == version, 20.0, 0.05, what=f"version {version} picked up")


def test_served_decisions_equal_in_process_act_and_new_versions_are_picked_up(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    first = _policy(1)
    save_policy(first, run_dir / "policy.safetensors", version=3)
    policy, version = load_versioned(run_dir)
    server = PolicyServer(TransportConfig(token="t0k"), ServedPolicy(policy, version, str(run_dir)),
                          watch=run_dir, loader=load_versioned, poll_s=0.05, max_agents=16)
    grid, mask, pos = _batch()
    try:
        with PolicyClient(f"127.0.0.1:{server.port}", auth=ClientAuth(token="t0k")) as client:
            info = client.config()
            assert (info.policy_version, info.obs_boxes, info.channels) == (3, 3, 9)
            assert json.loads(info.model_config_json) == json.loads(json.dumps(to_dict(TINY)))
            assert json.loads(info.grouping_config_json)["mode"] == "auto"
            hidden = None
            for _ in range(2):  # the GRU state goes out with one reply and comes back with the next request
                reply = client.act(ActInput(grid, mask, pos, hidden, greedy=True))
                local = first.act(grid, mask, pos, hidden, greedy=True, with_values=False)
                assert reply.policy_version == 3
                assert np.array_equal(reply.actions, local.actions)
                assert np.array_equal(reply.groups.group_id, local.groups.group_id)
                assert np.array_equal(reply.groups.order, local.groups.order)
                np.testing.assert_allclose(reply.groups.sigma, local.groups.sigma, rtol=1e-6)
                np.testing.assert_allclose(reply.hidden, local.hidden, rtol=1e-6)
                hidden = reply.hidden
            assert reply.hidden.shape == (2, 8, info.hidden_size)

            bad = ActInput(grid[:, :, :7], mask, pos)
            with pytest.raises(grpc.RpcError) as err:
                client.act(bad)
            assert err.value.code() is grpc.StatusCode.INVALID_ARGUMENT and "grid: shape" in err.value.details()
            with pytest.raises(grpc.RpcError) as err:
                client.act(ActInput(grid, mask, pos, np.zeros((2, 8, 3), np.float32)))
            assert err.value.code() is grpc.StatusCode.INVALID_ARGUMENT
            big = _batch(3)  # 24 agents > the server's 16
            with pytest.raises(grpc.RpcError) as err:
                client.act(ActInput(*big))
            assert err.value.code() is grpc.StatusCode.RESOURCE_EXHAUSTED and "at most 16" in err.value.details()

            second = _policy(2)
            save_policy(second, run_dir / "policy.safetensors", version=7)  # a newer version, written atomically
            _wait_for_version(client, 7)
            reply = client.act(ActInput(grid, mask, pos, greedy=True))
            assert reply.policy_version == 7
            assert np.array_equal(reply.actions, second.act(grid, mask, pos, greedy=True).actions)
            (run_dir / "policy.safetensors").write_bytes(b"not weights")  # a foreign file: skipped, still serving
            time.sleep(0.2)
            assert client.act(ActInput(grid, mask, pos, greedy=True)).policy_version == 7
        with PolicyClient(f"127.0.0.1:{server.port}") as anonymous, pytest.raises(grpc.RpcError) as err:
            anonymous.config()
        assert err.value.code() is grpc.StatusCode.UNAUTHENTICATED
    finally:
        server.stop(0)


def test_weights_and_version_come_from_one_read_of_a_file_replaced_meanwhile(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The cause of this file's once-flaky test: the watcher's first poll reloaded the served file, read its
    weights (version 3), the test wrote version 7, the loader then read the version from the new file, and the
    server swapped in version 3's weights as version 7 (never replaced, as 7 then looked current). Here the
    file is replaced right after the loader's first read, every time, not only under load."""
    path = tmp_path / "policy.safetensors"
    first, second = _policy(1), _policy(2)
    save_policy(first, path, version=3)
    original = Path.read_bytes
    replaced: list[bool] = []

    def read_then_replace(self: Path) -> bytes:
        data = original(self)
        if self == path and not replaced:
            replaced.append(True)
            save_policy(second, path, version=7)  # a run writes its next policy file in between
        return data

    monkeypatch.setattr(Path, "read_bytes", read_then_replace)
    policy, version = load_versioned(path)
    assert replaced and version == 3
    for name, value in policy.state_dict().items():
        torch.testing.assert_close(value, first.state_dict()[name])
    assert load_versioned(path)[1] == 7  # the next load sees the new file whole


def test_a_recurrent_policy_is_served_with_its_memory_in_the_hidden_state(tmp_path: Path) -> None:
    torch.manual_seed(3)
    policy = Policy(TINY.replace(recurrent=True, last_action=True), GroupingConfig(mode=GroupingMode.DISTANCE),
                    seed=0).eval()
    save_policy(policy, tmp_path / "policy.safetensors", version=1)
    loaded, version = load_versioned(tmp_path)
    server = PolicyServer(TransportConfig(), ServedPolicy(loaded, version, str(tmp_path)), max_agents=16)
    grid, mask, pos = _batch()
    try:
        with PolicyClient(f"127.0.0.1:{server.port}") as client:
            # The affect GRU's state, the memory's, the previous action's one-hot.
            assert client.config().hidden_size == policy.affect.hidden_size + TINY.embed_dim + 5 == policy.hidden_size
            hidden = None
            for _ in range(3):  # the memory goes out with each reply and changes the next decision's inputs
                reply = client.act(ActInput(grid, mask, pos, hidden, greedy=True))
                local = policy.act(grid, mask, pos, hidden, greedy=True, with_values=False)
                assert np.array_equal(reply.actions, local.actions)
                np.testing.assert_allclose(reply.hidden, local.hidden, rtol=1e-5, atol=1e-6)
                hidden = reply.hidden
            assert np.abs(policy.split_hidden(hidden)[1]).max() > 0
    finally:
        server.stop(0)
