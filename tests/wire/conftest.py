"""Fixtures of the wire tests: real gRPC servers on loopback, on ephemeral ports (port 0)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from env_server.grpc_server import EnvServer
from env_server.hosting import HostingConfig
from protos.transport import TransportConfig

TOKEN = "test-token-0123456789"
"""The shared token of the ``token_server`` fixture."""


@pytest.fixture(scope="module")
def env_server() -> Iterator[EnvServer]:
    """An environment server with small bounds (4 environments, 5000 agent slots, 1 MiB messages)."""
    server = EnvServer(TransportConfig(max_message_bytes=1 << 20),
                       HostingConfig(max_envs=4, max_agent_slots=5000, idle_timeout_s=0))
    yield server
    server.stop(0)


@pytest.fixture(scope="module")
def target(env_server: EnvServer) -> str:
    return f"127.0.0.1:{env_server.port}"
