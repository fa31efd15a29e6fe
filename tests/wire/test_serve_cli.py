"""``sosmarl serve-env`` / ``serve-policy``: bad flags are one line and exit 2; serve-policy serves a file."""

from __future__ import annotations

import re
import signal
import socket
from pathlib import Path

import pytest
import torch

from learner.config import ModelConfig
from learner.policy import Policy
from learner.weights_io import save_policy
from serving.client import PolicyClient
from sosmarl.cli import main
from tests.wire.wire_helpers import sosmarl_process


@pytest.mark.parametrize(("argv", "message"), [
    (["serve-env", "--port", "70000"], "port must be in 0..65535"),
    (["serve-env", "--token-file", "/nonexistent/token"], "--token-file '/nonexistent/token' cannot be read"),
    (["serve-env", "--tls-cert", __file__], "TLS needs both a certificate and a key"),
    (["serve-env", "--tls-cert", "/nonexistent.pem", "--tls-key", "/nonexistent.pem"], "is not a file"),
    (["serve-env", "--max-envs", "0"], "hosting bounds must be positive"),
    (["serve-policy", "--checkpoint", "/nonexistent/policy.safetensors"], "no policy weights at"),
    (["serve-policy", "--checkpoint", __file__, "--watch", "/nonexistent"], "--watch '/nonexistent' is not a run"),
])
def test_bad_serve_input_is_one_line(argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and message in err[0], err


def test_a_busy_port_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        assert main(["serve-env", "--port", str(port)]) == 2
    assert f"error: cannot serve on 127.0.0.1:{port}" in capsys.readouterr().err


def test_empty_token_file_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "token").write_text("\n")
    assert main(["serve-env", "--token-file", str(tmp_path / "token")]) == 2
    assert "is empty" in capsys.readouterr().err


@pytest.mark.slow  # starts a process (the fast lane starts none)
def test_serve_policy_command_serves_a_policy_file(tmp_path: Path) -> None:
    torch.manual_seed(0)
    save_policy(Policy(ModelConfig(embed_dim=16, num_heads=2)), tmp_path / "p.safetensors", version=5)
    (tmp_path / "token").write_text("tok\n")
    with sosmarl_process("serve-policy", "--checkpoint", str(tmp_path / "p.safetensors"), "--port", "0",
                         "--token-file", str(tmp_path / "token")) as proc:
        assert proc.stdout is not None
        lines = [proc.stdout.readline(), proc.stdout.readline()]
        assert lines[0].startswith("policy version 5 from"), lines
        match = re.match(r"serving sosmarl\.v1\.PolicyService on 127\.0\.0\.1:(\d+)", lines[1])
        assert match, lines
        from protos.transport import ClientAuth

        with PolicyClient(f"127.0.0.1:{match.group(1)}", auth=ClientAuth(token="tok")) as client:
            info = client.config()
        assert (info.policy_version, info.source) == (5, str(tmp_path / "p.safetensors"))
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0


def test_train_with_an_env_address_nobody_serves_is_one_line(tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket() as held:  # a free port, closed again: nobody listens there
        held.bind(("127.0.0.1", 0))
        port = held.getsockname()[1]
    argv = ["train", "--scenario", "close-1b2a-10", "--run-dir", str(tmp_path / "run"),
            "--set", f"rollout.env_address=127.0.0.1:{port}"]
    assert main(argv) == 2
    assert f"error: UNAVAILABLE: no env server answers at 127.0.0.1:{port}" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
