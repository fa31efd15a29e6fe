"""A bounded load test on loopback against ``sosmarl serve-env`` in its own process: 16 concurrent clients,
10,000 steps in all, no error, no lost step, flat server memory; then the command stops cleanly on SIGTERM."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from env_server.client import EnvClient
from env_server.remote_types import EnvSpec
from protos.transport import check_health, open_channel
from tests.wire.wire_helpers import SMALL_MAP

ROOT = Path(__file__).resolve().parents[2]
CLIENTS = 16
STEPS_EACH = 625  # 16 x 625 = 10,000 steps
CHECKPOINTS = (STEPS_EACH // 4, STEPS_EACH // 2, 3 * STEPS_EACH // 4, STEPS_EACH)


def _rss_kib(pid: int) -> int:
    status = Path(f"/proc/{pid}/status").read_text()
    match = re.search(r"^VmRSS:\s+(\d+) kB", status, re.M)
    assert match is not None
    return int(match.group(1))


@pytest.fixture()
def served() -> Iterator[tuple[subprocess.Popen[str], str]]:
    proc = subprocess.Popen([sys.executable, "-m", "sosmarl", "serve-env", "--port", "0", "--max-envs", "32"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        match = re.match(r"serving sosmarl\.v1\.EnvService on 127\.0\.0\.1:(\d+)", line)
        assert match, f"unexpected first line {line!r}; stderr: {proc.stderr.read() if proc.stderr else ''}"
        yield proc, f"127.0.0.1:{match.group(1)}"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.slow
def test_sixteen_clients_ten_thousand_steps(served: tuple[subprocess.Popen[str], str]) -> None:
    proc, target = served
    errors: list[BaseException] = []
    rss: dict[int, list[int]] = {c: [] for c in CHECKPOINTS}
    barrier = threading.Barrier(CLIENTS, timeout=60)
    finals: list[tuple[int, int, int]] = []

    def client(index: int) -> None:
        try:
            spec = EnvSpec(ascii_map=SMALL_MAP, max_steps=10_000, seed=index)
            with EnvClient(target, spec, timeout=60) as env:
                rng = np.random.default_rng(index)
                barrier.wait()
                for t in range(1, STEPS_EACH + 1):
                    env.step(rng.integers(0, 5, (1, 2)))  # raises on any status, and on a lost step (DATA_LOSS)
                    env.observe()
                    if t in rss and index == 0:
                        rss[t].append(_rss_kib(proc.pid))
                finals.append((env.step_calls, int(env.steps[0]), int(env.state().last_action.shape[1])))
        except BaseException as err:  # reported below, with every other client's
            errors.append(err)
            barrier.abort()

    threads = [threading.Thread(target=client, args=(i,)) for i in range(CLIENTS)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=300)
    assert not errors, errors[:3]
    # both sides counted every step: the server's count (checked on every reply) and the copy's own step counter
    assert finals == [(STEPS_EACH, STEPS_EACH, 2)] * CLIENTS
    samples = [rss[c][0] for c in CHECKPOINTS]
    assert max(samples) - samples[0] < 16 * 1024, f"server RSS grew: {samples} KiB at {CHECKPOINTS} steps"
    with open_channel(target) as channel:
        assert check_health(channel) == "SERVING"
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=30) == 0
