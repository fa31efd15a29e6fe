"""Both servers count and time their calls (``sosmarl_grpc_*``), over real loopback gRPC, read back from the
server's registry and scraped from its metrics port; ``--metrics-port`` errors are one line and exit 2."""

from __future__ import annotations

import re
import signal
import socket
import urllib.request
from pathlib import Path

import grpc
import numpy as np
import pytest
import torch
from prometheus_client.parser import text_string_to_metric_families

from env_server.client import EnvClient, RemoteEnvError
from env_server.grpc_server import EnvServer
from env_server.hosting import HostingConfig
from env_server.remote_types import EnvSpec
from learner.config import ModelConfig
from learner.policy import Policy
from protos.transport import ClientAuth, GrpcMetrics, TransportConfig, check_health, open_channel
from serving.client import PolicyClient
from serving.holder import ServedPolicy
from serving.server import PolicyServer
from serving.types import ActInput
from sosmarl.cli import main
from tests.wire.wire_helpers import SMALL_MAP, sosmarl_process

ROOT = Path(__file__).resolve().parents[2]
ENV = "sosmarl.v1.EnvService"
POLICY = "sosmarl.v1.PolicyService"


def _count(metrics: GrpcMetrics, service: str, method: str, code: str) -> float:
    labels = {"service": service, "method": method, "code": code}
    return metrics.registry.get_sample_value("sosmarl_grpc_requests_total", labels) or 0.0


def _observed(metrics: GrpcMetrics, service: str, method: str) -> float:
    labels = {"service": service, "method": method}
    return metrics.registry.get_sample_value("sosmarl_grpc_request_seconds_count", labels) or 0.0


def _scrape(port: int) -> dict[tuple[str, frozenset[tuple[str, str]]], float]:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=10) as reply:
        text = reply.read().decode()
    return {(s.name, frozenset(s.labels.items())): s.value
            for family in text_string_to_metric_families(text) for s in family.samples}


def test_env_server_counts_good_and_refused_calls_by_code() -> None:
    server = EnvServer(TransportConfig(token="tok"), HostingConfig(max_envs=2, idle_timeout_s=0))
    auth = ClientAuth(token="tok")
    target = f"127.0.0.1:{server.port}"
    try:
        metrics_port = server.running.serve_metrics(0)
        with EnvClient(target, EnvSpec(ascii_map=SMALL_MAP, n_envs=2, seed=0), auth=auth) as env:
            for _ in range(3):
                env.step(np.zeros((2, 2), np.int64))
            with pytest.raises(RemoteEnvError) as bad:
                env.step(np.full((2, 2), 9))  # out of range
            assert bad.value.code == "INVALID_ARGUMENT"
        with pytest.raises(RemoteEnvError) as refused:  # no token
            EnvClient(target, EnvSpec(ascii_map=SMALL_MAP), auth=ClientAuth(token="wrong"))
        assert refused.value.code == "UNAUTHENTICATED"
        with open_channel(target) as channel:
            assert check_health(channel) == "SERVING"
            with pytest.raises(grpc.RpcError):
                channel.unary_unary("/sosmarl.v1.EnvService/NoSuchMethod")(b"", timeout=10)
        m = server.running.metrics
        assert _count(m, ENV, "Create", "OK") == 1 and _count(m, ENV, "Close", "OK") == 1
        assert _count(m, ENV, "Step", "OK") == 3 and _count(m, ENV, "Step", "INVALID_ARGUMENT") == 1
        assert _count(m, ENV, "Create", "UNAUTHENTICATED") == 1
        assert _count(m, "grpc.health.v1.Health", "Check", "OK") == 1
        assert _observed(m, ENV, "Step") == 4  # every Step timed, refused ones too
        assert m.registry.get_sample_value("sosmarl_grpc_request_seconds_sum",
                                           {"service": ENV, "method": "Step"}) > 0
        scraped = _scrape(metrics_port)
        methods = {dict(labels).get("method") for name, labels in scraped if name == "sosmarl_grpc_requests_total"}
        assert "NoSuchMethod" not in methods  # unknown names never become labels
        step = frozenset({"service": ENV, "method": "Step", "code": "OK"}.items())
        assert scraped[("sosmarl_grpc_requests_total", step)] == 3
        inf = frozenset({"service": ENV, "method": "Step", "le": "+Inf"}.items())
        assert scraped[("sosmarl_grpc_request_seconds_bucket", inf)] == 4
    finally:
        server.stop(0)
    with pytest.raises(OSError):  # stop() closed the metrics port too
        urllib.request.urlopen(f"http://127.0.0.1:{metrics_port}/metrics", timeout=2)


def test_policy_server_counts_its_calls_in_its_own_registry(tmp_path: Path) -> None:
    torch.manual_seed(0)
    policy = Policy(ModelConfig(embed_dim=16, num_heads=2))
    first = PolicyServer(TransportConfig(), ServedPolicy(policy, 1, "p"))
    second = PolicyServer(TransportConfig(), ServedPolicy(policy, 1, "p"))
    try:
        with PolicyClient(f"127.0.0.1:{first.port}") as client:
            assert client.config().policy_version == 1
            assert client.config().policy_version == 1
            grid = np.zeros((1, 2, 7, 11, 11), np.uint8)  # 7 channels: a policy of x=3 wants 9
            with pytest.raises(grpc.RpcError) as err:
                client.act(ActInput(grid, np.zeros((1, 2, 3), bool), np.zeros((1, 2, 2), np.int16)))
            assert err.value.code() is grpc.StatusCode.INVALID_ARGUMENT
        m = first.running.metrics
        assert _count(m, POLICY, "GetConfig", "OK") == 2 and _count(m, POLICY, "Act", "INVALID_ARGUMENT") == 1
        assert _observed(m, POLICY, "Act") == 1
        assert _count(second.running.metrics, POLICY, "GetConfig", "OK") == 0  # one registry per server
    finally:
        first.stop(0)
        second.stop(0)


@pytest.mark.parametrize("command", ["serve-env", "serve-policy"])
def test_metrics_port_errors_are_one_line(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    extra = ["--checkpoint", str(ROOT / "policies" / "arena-1b2a-10.safetensors")] if command == "serve-policy" else []
    assert main([command, *extra, "--port", "0", "--metrics-port", "70000"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error: --metrics-port must be in 0..65535" in err[0], err
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        assert main([command, *extra, "--port", "0", "--metrics-port", str(port)]) == 2
    errors = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and f"error: cannot serve metrics on 127.0.0.1:{port}" in errors[0], errors


@pytest.mark.slow  # starts a process (the fast lane starts none)
def test_serve_env_command_serves_its_metrics_port() -> None:
    with sosmarl_process("serve-env", "--port", "0", "--metrics-port", "0") as proc:
        assert proc.stdout is not None
        serving, metrics = proc.stdout.readline(), proc.stdout.readline()
        grpc_port = re.match(r"serving sosmarl\.v1\.EnvService on 127\.0\.0\.1:(\d+)", serving)
        metrics_port = re.match(r"metrics on http://127\.0\.0\.1:(\d+)/metrics", metrics)
        assert grpc_port and metrics_port, (serving, metrics)
        with open_channel(f"127.0.0.1:{grpc_port.group(1)}") as channel:
            assert check_health(channel) == "SERVING"
        check = frozenset({"service": "grpc.health.v1.Health", "method": "Check", "code": "OK"}.items())
        assert _scrape(int(metrics_port.group(1)))[("sosmarl_grpc_requests_total", check)] == 1
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0
