"""Throughput of the whole training service vs its parts, measured side by side in one run.

    .venv/bin/python benchmarks/bench_service.py --scenario close-2b4a-30 --seconds 60

1. learner alone: the plain Learner in this process (``learner.threads`` torch
   threads) updating on real batches from a RolloutWorker;
2. rollout alone: the run's rollout actors on a local Ray cluster, stepping
   and acting as fast as they can with nobody consuming their batches;
3. the service: ``run_training`` in the local mode (rollout actors, probe
   pool, learner actor, weight store), agent-steps consumed by the learner
   per second between its first and last update;
and the object store's use sampled during the service run (it must stay
flat: every queue is bounded), and the service's time breakdown: the share of
wall time each process spent in each phase (``sosmarl_time_seconds_total``).
Prints a table, the ratio service / slower part, and the machine; ``--out
FILE.json`` keeps the figures.

``--baseline`` measures a second side first in the same run: a run config
YAML (other settings, this code), or a git revision (that commit's code and
defaults, run from a temporary worktree with this checkout's .venv), e.g.
``--baseline 3d925ae`` for the learner before docs/PERFORMANCE.md's rewrite.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import ray
import torch

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from actors.cluster import start_ray, stop_ray  # noqa: E402
from actors.ray_actors import rollout_actor, weight_store_actor  # noqa: E402
from actors.rollout import RolloutSettings, RolloutWorker  # noqa: E402
from actors.run_config import RunConfig, load_run_config  # noqa: E402
from actors.run_dir import RunDirectory  # noqa: E402
from actors.wiring import Progress, resolve_scenario, run_training  # noqa: E402
from learner.policy import Policy  # noqa: E402
from learner.weights_io import policy_bytes  # noqa: E402
from learner.update import Learner  # noqa: E402


def learner_alone(config: RunConfig, seconds: float) -> float:
    """Agent-steps per second the plain learner consumes (the batches are made beforehand)."""
    torch.set_num_threads(config.learner.threads)
    scenario = resolve_scenario(config)
    settings = RolloutSettings(config.rollout.envs_per_worker, config.rollout.length, seed=1, map_seed=config.map_seed)
    worker = RolloutWorker(0, scenario, settings, config.model, config.grouping)
    learner = Learner(Policy(config.model, config.grouping, seed=config.seed), config.learner, config.loss)
    worker.set_weights(learner.weights())
    batches = [worker.rollout() for _ in range(3)]
    learner.update(batches[0])  # warm-up (allocations, first-call overheads)
    done, start, i = 0, time.perf_counter(), 0
    while time.perf_counter() - start < seconds:
        batch = batches[i % len(batches)]
        learner.update(type(batch)(**{**batch.__dict__, "policy_version": learner.version}))
        done += batch.agent_steps
        i += 1
    return done / (time.perf_counter() - start)


def rollout_alone(config: RunConfig, seconds: float) -> float:
    """Agent-steps per second of the run's rollout actors with no learner."""
    scenario = resolve_scenario(config)
    store = weight_store_actor().remote()
    policy = Policy(config.model, config.grouping, seed=config.seed)
    ray.get(store.publish.remote(0, [ray.put(policy_bytes(policy, 0))]))
    cls = rollout_actor(config)
    workers = [cls.remote(i, scenario, config, store) for i in range(config.rollout.num_workers)]
    ray.get([w.rollout.remote() for w in workers])  # warm-up: actor start, first compile
    in_flight = {w.rollout.remote(): w for w in workers}
    done, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        ready, _ = ray.wait(list(in_flight), num_returns=1)
        worker = in_flight.pop(ready[0])
        done += config.rollout.env_steps_per_batch * scenario.n_agents
        in_flight[worker.rollout.remote()] = worker
    elapsed = time.perf_counter() - start
    for w in (*workers, store):
        ray.kill(w)
    return done / elapsed


def object_store_mib() -> tuple[float, int]:
    from ray._private.internal_api import memory_summary

    # This driver's own cluster: with no address Ray looks for one and fails when several run on the machine.
    text = memory_summary(address=ray.get_runtime_context().gcs_address, stats_only=True)
    match = re.search(r"Plasma memory usage (\d+) MiB, (\d+) objects", text)
    return (float(match.group(1)), int(match.group(2))) if match else (float("nan"), -1)


def breakdown_lines(breakdown: dict[str, dict[str, float]]) -> list[str]:
    """Per process: its phases' shares of the process's accounted wall time, largest first."""
    lines = []
    for process, phases in sorted(breakdown.items()):
        total = sum(phases.values())
        parts = ", ".join(f"{phase} {seconds / total:5.1%}" for phase, seconds in
                          sorted(phases.items(), key=lambda kv: -kv[1]))
        lines.append(f"{process:8s} ({total:6.1f} s): {parts}")
    return lines


def service(config: RunConfig, seconds: float) -> tuple[float, list[tuple[float, float, int]], Progress]:
    """Agent-steps per second consumed by the learner in a full run, and object-store samples."""
    samples: list[tuple[float, float, int]] = []
    seen: list[tuple[float, int]] = []
    stop = threading.Event()
    start = time.monotonic()

    def watch(p: Progress) -> None:
        seen.append((time.monotonic(), p.agent_steps))
        if not samples or time.monotonic() - samples[-1][0] - start > 5.0:
            mib, objects = object_store_mib()
            samples.append((time.monotonic() - start, mib, objects))
        if len(seen) > 1 and seen[-1][0] - seen[0][0] >= seconds:
            stop.set()

    with tempfile.TemporaryDirectory() as tmp:
        run_dir = RunDirectory(Path(tmp) / "bench")
        run_dir.create(config)
        progress = run_training(config, run_dir, on_progress=watch, stop=stop)
    (t0, s0), (t1, s1) = seen[0], seen[-1]
    return (s1 - s0) / (t1 - t0), samples, progress


def measure(label: str, config: RunConfig, seconds: float) -> dict[str, object]:
    """Learner alone, rollout alone and the whole service for one config (Ray already started)."""
    print(f"[{label}] {config.rollout.num_workers} rollout workers x {config.rollout.envs_per_worker} copies x "
          f"{config.rollout.length} steps, {config.probe.num_workers} probe workers, learner passes "
          f"{config.learner.passes} + {config.learner.replay_steps} replay steps", flush=True)
    learner_rate = learner_alone(config, seconds)
    print(f"[{label}] learner alone : {learner_rate:10.0f} agent-steps/s", flush=True)
    rollout_rate = rollout_alone(config, seconds)
    print(f"[{label}] rollout alone : {rollout_rate:10.0f} agent-steps/s", flush=True)
    service_rate, samples, progress = service(config, seconds)
    slower = min(learner_rate, rollout_rate)
    print(f"[{label}] service       : {service_rate:10.0f} agent-steps/s consumed by the learner")
    print(f"[{label}] service / slower part = {service_rate / slower:.2f} (target >= 0.70); "
          f"mean policy lag {progress.policy_lag:.2f}")
    print(f"[{label}] object store during the service run (s, MiB, objects): "
          + ", ".join(f"({t:.0f}, {m:.0f}, {o})" for t, m, o in samples), flush=True)
    print(f"[{label}] service / learner alone = {service_rate / learner_rate:.2f} (target >= 0.90)")
    for line in breakdown_lines(progress.time_breakdown):
        print(f"[{label}] time breakdown {line}", flush=True)
    return {"learner_alone": learner_rate, "rollout_alone": rollout_rate, "service": service_rate,
            "ratio": service_rate / slower, "policy_lag": progress.policy_lag, "object_store": samples,
            "time_breakdown": progress.time_breakdown}


def measure_revision(rev: str, argv: list[str]) -> dict[str, object]:
    """This benchmark at git revision ``rev`` (its code, its defaults) with the same arguments, in a subprocess."""
    with tempfile.TemporaryDirectory(prefix="bench-rev-") as tmp:
        tree = Path(tmp) / "tree"
        out = Path(tmp) / "baseline.json"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(tree), rev], check=True)
        try:
            (tree / ".venv").symlink_to(ROOT / ".venv")
            env = {**os.environ, "NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
            print(f"[baseline] revision {rev}: {tree / 'benchmarks' / 'bench_service.py'}", flush=True)
            subprocess.run([sys.executable, "benchmarks/bench_service.py", *argv, "--out", str(out)], cwd=tree,
                           env=env, check=True)
            return json.loads(out.read_text())["config"]
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], check=False)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="close-2b4a-30")
    parser.add_argument("--seconds", type=float, default=60.0, help="measuring time of each part")
    parser.add_argument("--config", type=Path, help="run config YAML (default: the built-in defaults)")
    parser.add_argument("--baseline",
                        help="measured first in the same run, for a side-by-side ratio: a run config YAML, or a git "
                             "revision whose code and defaults are measured with the same arguments")
    parser.add_argument("--set", action="append", default=[], dest="settings", metavar="KEY=VALUE")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    fixed = [f"scenario={args.scenario}", "limits.env_steps=1000000000", "limits.eval_every=0",
             "limits.checkpoint_every=1000000"]
    config = load_run_config(args.config, [*fixed, *args.settings])
    print(f"machine: {platform.machine()} {platform.processor() or ''}, {os.cpu_count()} CPUs, "
          f"torch {torch.__version__}, ray {ray.__version__}; scenario {args.scenario}")
    results: dict[str, object] = {"scenario": args.scenario, "machine": platform.machine(), "cpus": os.cpu_count()}
    if args.baseline is not None and not Path(args.baseline).is_file():
        argv = ["--scenario", args.scenario, "--seconds", str(args.seconds)]
        argv += ["--config", str(args.config)] if args.config else []
        results["baseline"] = measure_revision(args.baseline, argv + [a for s in args.settings for a in ("--set", s)])
    start_ray(config.cluster)
    try:
        if args.baseline is not None and Path(args.baseline).is_file():
            results["baseline"] = measure("baseline", load_run_config(Path(args.baseline), [*fixed, *args.settings]),
                                          args.seconds)
        results["config"] = measure("config", config, args.seconds)
    finally:
        stop_ray()
    if args.baseline is not None:
        base, new = results["baseline"], results["config"]
        print(f"config / baseline: learner alone {new['learner_alone'] / base['learner_alone']:.2f}x, "
              f"rollout alone {new['rollout_alone'] / base['rollout_alone']:.2f}x, "
              f"service {new['service'] / base['service']:.2f}x")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
