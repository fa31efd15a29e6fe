"""The wire's cost: remote env steps against in-process steps, policy-service latency against ``Policy.act``.

    .venv/bin/python benchmarks/bench_wire.py [--seconds 3] [--copies 1 8 32 64] [--calls 200]

Both servers run as ``sosmarl serve-env`` / ``sosmarl serve-policy`` in their own process on loopback;
each in-process figure is measured in this process in the same run, alternating with its remote twin
(slices of 0.2 s, or call by call) so that both see the same load on a shared machine.

- env: agent-steps/s of ``BoxPushCore.step`` + ``observe`` + ``state`` (what one remote Step returns) against
  ``EnvClient.step`` + ``observe`` + ``state`` (one call), for a 4-agent and a 100-agent scenario, with one
  copy and with more copies per request (``--copies``); the ratio in-process / remote is the slowdown.
- policy: latency of one decision (``Policy.act``, sampled, no values) for 8 and 100 agents, p50/p99 over
  ``--calls`` calls, in-process and through the policy service (both with one torch thread).
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench_env import cpu_model  # noqa: E402  (benchmarks/ is a folder of scripts, not a package)

from env_server.client import EnvClient  # noqa: E402
from env_server.core import BoxPushCore  # noqa: E402
from env_server.remote_types import EnvSpec  # noqa: E402
from env_server.scenarios import build_layout, get_scenario  # noqa: E402

ENV_SCENARIOS = ("close-2b4a-30", "close-50b100a-100")
"""A 4-agent and a 100-agent scenario."""
POLICY_SCENARIOS = ("close-4b8a-30", "close-50b100a-100")
"""Observations of 8 and of 100 agents."""


@contextmanager
def serving(*argv: str) -> Iterator[str]:
    """Start ``sosmarl ARGV --port 0`` and yield its address; stop it on exit."""
    proc = subprocess.Popen([sys.executable, "-m", "sosmarl", *argv, "--port", "0"], cwd=ROOT, text=True,
                            stdout=subprocess.PIPE, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            match = re.match(r"serving \S+ on (\S+)", line)
            if match:
                break
        else:
            raise SystemExit(f"sosmarl {argv[0]} did not start")
        yield match.group(1)
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def rates(steps: tuple[Callable[[], None], Callable[[], None]], agents_per_step: int, seconds: float,
          slice_s: float = 0.2) -> tuple[float, float]:
    """Agent-steps per second of two step functions, run in alternating slices of ``slice_s`` for about
    ``seconds`` each: on a shared machine both see the same load."""
    for step in steps:
        for _ in range(3):  # warm-up
            step()
    counts, spent = [0, 0], [0.0, 0.0]
    while min(spent) < seconds:
        for i, step in enumerate(steps):
            start = time.perf_counter()
            while time.perf_counter() - start < slice_s:
                step()
                counts[i] += 1
            spent[i] += time.perf_counter() - start
    return counts[0] * agents_per_step / spent[0], counts[1] * agents_per_step / spent[1]


def bench_env(target: str, name: str, copies: int, seconds: float) -> tuple[float, float]:
    scenario = get_scenario(name)
    core = BoxPushCore(build_layout(scenario, 0), n_envs=copies, mode=scenario.mode, max_steps=scenario.max_steps,
                       seed=0, auto_reset=True)
    client = EnvClient(target, EnvSpec(scenario=name, n_envs=copies, auto_reset=True))
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 5, (64, copies, scenario.n_agents)).astype(np.int8)
    agents = copies * scenario.n_agents

    def step_on(world: BoxPushCore | EnvClient) -> Callable[[], None]:
        t = [0]

        def step() -> None:
            world.step(actions[t[0] % 64])
            world.observe()
            world.state()
            t[0] += 1
        return step

    local, remote = rates((step_on(core), step_on(client)), agents, seconds)
    client.close()
    return local, remote


def percentiles(calls: tuple[Callable[[], None], Callable[[], None]], n: int) -> list[tuple[float, float]]:
    """p50 and p99 latency (ms) of two calls, made alternately ``n`` times each (the same load for both)."""
    for _ in range(5):  # warm-up
        for call in calls:
            call()
    times: list[list[float]] = [[], []]
    for _ in range(n):
        for i, call in enumerate(calls):
            start = time.perf_counter()
            call()
            times[i].append(time.perf_counter() - start)
    return [tuple(float(v) for v in np.percentile(np.array(t) * 1e3, [50, 99])) for t in times]  # type: ignore[misc]


def bench_policy(calls: int) -> list[tuple[str, int, tuple[float, float], tuple[float, float]]]:
    import torch

    from learner.policy import Policy
    from learner.weights_io import save_policy
    from serving.client import PolicyClient
    from serving.types import ActInput

    torch.set_num_threads(1)  # as serve-policy does
    torch.manual_seed(0)
    policy = Policy()  # the default networks (an untrained policy costs what a trained one does)
    policy.eval()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        weights = Path(tmp) / "policy.safetensors"
        save_policy(policy, weights, version=1)
        with serving("serve-policy", "--checkpoint", str(weights)) as target, PolicyClient(target) as client:
            for name in POLICY_SCENARIOS:
                scenario = get_scenario(name)
                core = BoxPushCore(build_layout(scenario, 0), n_envs=1, seed=0)
                obs, pos = core.observe(), core.state().agent_pos
                request = ActInput(obs.grid, obs.box_mask, pos)
                local, remote = percentiles(
                    (lambda: policy.act(obs.grid, obs.box_mask, pos, with_values=False), lambda: client.act(request)),
                    calls)
                rows.append((name, scenario.n_agents, local, remote))
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="seconds per env measurement (default 3)")
    parser.add_argument("--copies", type=int, nargs="+", default=[1, 8, 32, 64], metavar="E",
                        help="copies per request to measure (default 1 8 32 64)")
    parser.add_argument("--calls", type=int, default=200, help="policy calls per latency measurement (default 200)")
    args = parser.parse_args()
    print(f"machine: {cpu_model()}, {platform.machine()}, {os.cpu_count()} CPUs, python {platform.python_version()}, "
          f"load average {os.getloadavg()[0]:.1f} at the start")
    print("\nenv step (+ observe + state), agent-steps/s; ratio = in-process / remote")
    with serving("serve-env") as target:
        for name in ENV_SCENARIOS:
            for copies in args.copies:
                local, remote = bench_env(target, name, copies, args.seconds)
                print(f"  {name:18s} E={copies:<3d} in-process {local:12,.0f}   remote {remote:12,.0f}   "
                      f"ratio {local / remote:5.2f}x", flush=True)
    print("\npolicy decision latency, ms (p50 / p99); one torch thread on each side")
    for name, agents, local, remote in bench_policy(args.calls):
        print(f"  {agents:4d} agents ({name:18s}) in-process {local[0]:7.2f} / {local[1]:7.2f}   "
              f"service {remote[0]:7.2f} / {remote[1]:7.2f}   p50 ratio {remote[0] / local[0]:4.2f}x", flush=True)
    print(f"\nload average at the end: {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
