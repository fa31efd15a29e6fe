"""``sosmarl serve-policy --follow RUN_ID``: the run's published versions from its run store (the local one and
the machine's real Redis), each newer one swapped in while serving; the flag combinations it refuses."""

from __future__ import annotations

import re
import signal
import socket
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch

from env_server.core import BoxPushCore
from env_server.scenarios import build_layout, get_scenario
from learner.config import ModelConfig
from learner.policy import Policy
from learner.weights_io import policy_bytes, policy_from_bytes
from protos.transport import TransportConfig
from runstore.base import PublishedPolicy, RunRecord, RunStatus, RunStore, StoreUnavailable
from runstore.local import LocalRunStore
from serving.client import PolicyClient
from serving.holder import PolicyHolder, ServedPolicy
from serving.server import PolicyServer
from serving.types import ActInput, ActOutput
from serving.updaters import StoreFollower
from sosmarl.cli import main
from sosmarl.commands.serve_policy_cmd import first_published
from tests.waiting import wait_until
from tests.wire.wire_helpers import sosmarl_process

REDIS_URL = "redis://127.0.0.1:6379/14"
"""A database of its own (the run-store tests use 13); the test deletes its run's keys."""
DEADLINE_S = 30.0
"""Bound on how long a published version may take to be served (a loaded 2-core machine: generous)."""


def _weights(seed: int, version: int) -> bytes:
    torch.manual_seed(seed)
    return policy_bytes(Policy(ModelConfig(embed_dim=16, num_heads=2)), version)


def _observations() -> ActInput:
    core = BoxPushCore(build_layout(get_scenario("close-2b4a-30"), 0), n_envs=1, seed=1)
    obs = core.observe()
    return ActInput(obs.grid, obs.box_mask, core.state().agent_pos, greedy=True)


@pytest.fixture
def redis_store() -> Iterator[RunStore]:
    """The machine's Redis, database 14; every key of the runs the test made is deleted afterwards."""
    try:
        socket.create_connection(("127.0.0.1", 6379), timeout=1).close()
    except OSError:
        pytest.skip("no Redis server on 127.0.0.1:6379")
    from runstore.redis_store import RedisRunStore

    store = RedisRunStore(REDIS_URL)
    run_ids: list[str] = []
    store.test_run_ids = run_ids  # type: ignore[attr-defined]
    yield store
    for run_id in run_ids:
        store.delete_run(run_id)
    store.close()


def _new_run(store: RunStore) -> str:
    run_id = f"test-follow-{uuid.uuid4().hex[:8]}"
    getattr(store, "test_run_ids", []).append(run_id)
    store.put_run(RunRecord(run_id, RunStatus.RUNNING, time.time(), "h", f"/runs/{run_id}"))
    return run_id


def _serves_version_2_after_its_publication(store: RunStore, run_id: str, port: int) -> None:
    """Version 1 is served; once version 2 is published, an Act call reports it (and decides with it)."""
    request = _observations()
    with PolicyClient(f"127.0.0.1:{port}") as client:
        assert client.act(request).policy_version == 1
        second = _weights(2, 2)
        store.publish_policy(run_id, 2, second, time.time())

        def reply_of_version_2() -> ActOutput | None:
            reply = client.act(request)
            return reply if reply.policy_version == 2 else None

        reply = wait_until(reply_of_version_2, DEADLINE_S, 0.05, what="version 2 served")
        expected = policy_from_bytes(second)[0].eval().act(request.grid, request.box_mask, request.agent_pos,
                                                           greedy=True)
        assert np.array_equal(reply.actions, expected.actions)  # the new weights, not only the new number
        assert client.config().source == f"{run_id} in the {store.description}"


def test_serve_policy_command_follows_a_run_in_redis(redis_store: RunStore) -> None:
    """The command in its own process, on the machine's real Redis (pub/sub notifications)."""
    run_id = _new_run(redis_store)
    redis_store.publish_policy(run_id, 1, _weights(1, 1), time.time())
    with sosmarl_process("serve-policy", "--follow", run_id, "--run-store", REDIS_URL, "--port", "0") as proc:
        assert proc.stdout is not None
        first, serving = proc.stdout.readline(), proc.stdout.readline()
        assert first.startswith(f"policy version 1 from {run_id} in the Redis run store"), first
        match = re.match(r"serving sosmarl\.v1\.PolicyService on 127\.0\.0\.1:(\d+)", serving)
        assert match, (first, serving)
        _serves_version_2_after_its_publication(redis_store, run_id, int(match.group(1)))
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0
        assert proc.stderr is not None and "now serving policy version 2" in proc.stderr.read()


def test_a_server_follows_a_run_in_the_local_store(tmp_path: Path) -> None:
    """The command's parts in this process (a second interpreter start costs more than the test), on files."""
    store = LocalRunStore(tmp_path)
    run_id = _new_run(store)
    store.publish_policy(run_id, 1, _weights(1, 1), time.time())
    policy, version, source = first_published(store, run_id)
    server = PolicyServer(TransportConfig(), ServedPolicy(policy, version, source),
                          follow=lambda holder: StoreFollower(holder, store, run_id, log=lambda line: None))
    try:
        _serves_version_2_after_its_publication(store, run_id, server.port)
    finally:
        server.stop(0)


class _FlakyStore(LocalRunStore):
    """A local store that is away while ``away`` is set."""

    def __init__(self, root: Path) -> None:
        super().__init__(root)
        self.away = threading.Event()

        self.refusals = 0  # waits refused while away: each one is a retry of the follower

    def wait_for_policy(self, run_id: str, after_version: int, timeout: float) -> PublishedPolicy | None:
        if self.away.is_set():
            self.refusals += 1
            raise StoreUnavailable("test store away")
        return super().wait_for_policy(run_id, after_version, timeout)


def test_follower_skips_bad_versions_and_outlasts_an_outage(tmp_path: Path) -> None:
    store = _FlakyStore(tmp_path)
    run_id = _new_run(store)
    holder = PolicyHolder(ServedPolicy(policy_from_bytes(_weights(1, 1))[0], 1, "first"))
    lines: list[str] = []
    follower = StoreFollower(holder, store, run_id, wait_s=0.1, retry_s=(0.05, 0.1), log=lines.append).start()
    try:
        store.publish_policy(run_id, 2, b"not weights", time.time())
        wait_until(lambda: any("skipped version 2" in line for line in lines), DEADLINE_S, what="the skip line")
        store.away.set()
        wait_until(lambda: any("unavailable" in line for line in lines), DEADLINE_S, what="the outage warning")
        store.publish_policy(run_id, 3, _weights(3, 3), time.time())
        retried = store.refusals
        wait_until(lambda: store.refusals >= retried + 2, DEADLINE_S, what="two retries after the publication")
        assert holder.current.version == 1  # still serving through the outage
        store.away.clear()
        wait_until(lambda: holder.current.version == 3, DEADLINE_S, what=f"version 3 served ({lines})")
        assert any("is back" in line for line in lines)
        assert sum("unavailable" in line for line in lines) == 1  # one warning per outage
    finally:
        store.away.clear()
        follower.stop()


@pytest.mark.parametrize(("argv", "message"), [
    ([], "give one of --checkpoint PATH or --follow RUN_ID"),
    (["--checkpoint", "p.safetensors", "--follow", "r"], "give one of --checkpoint PATH or --follow RUN_ID"),
    (["--follow", "r", "--watch", "."], "--watch RUN_DIR polls a run directory, --follow RUN_ID a run store"),
    (["--checkpoint", "p.safetensors", "--run-store", "redis://127.0.0.1:6379/14"], "--run-store names the store"),
    (["--follow", "r", "--run-store", "http://127.0.0.1/"], "expected redis://"),
    (["--follow", "no-such-run", "--run-store", "{tmp}"], "no run 'no-such-run' in the local run store"),
    (["--follow", "r", "--run-store", "{tmp}", "--metrics-port", "-1"], "--metrics-port must be in 0..65535"),
])
def test_bad_follow_input_is_one_line(argv: list[str], message: str, tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert main(["serve-policy", *argv, "--port", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and message in err[0], err
