"""Probe speed and label quality (docs/PROBE.md, "Measured").

Prints, for the machine it runs on:
1. labels per second of one in-process ProbeWorker at 4, 100 and 1000 agents
   (close-2b4a-30, close-50b100a-100, close-500b1000a-300; windows of W = 8
   states from random rollouts), with the time split per request;
2. at 1000 agents, one sweep of all agents x 4 alternatives: the local
   ``core.counterfactual`` vs copying and stepping the whole world per
   deviation (``core.branch`` over 4N joint actions), measured side by side,
   and the per-box ``EffectSweep``;
3. the probe pool on a local single-node Ray cluster (2 CPUs, one probe
   actor) fed at the default request rate of one policy-driven rollout worker
   on close-2b4a-30: label lag, drops; and the pool's throughput with its queue kept full;
4. the scoring nets' separation of the hand-made scenes' cases after a short
   training run (``learner.scoring_update``);
5. the reach labels (``probe.reach_horizon``): the share of positive pair-steps
   and the cost per request, against none, side by side.

Run: ``.venv/bin/python benchmarks/bench_probe.py [--skip-pool]`` (about 2-3 minutes on 2 busy cores).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import torch  # noqa: E402

from actors.cluster import local_ray  # noqa: E402
from actors.probe import ProbeConfig, ProbeRequest, ProbeWorker, probe_actor_class  # noqa: E402
from actors.probe_pool import ProbePool  # noqa: E402
from actors.probe_scenes import SCENES, record_scene, window_requests  # noqa: E402
from env_server.constants import ACTION_DELTAS, NUM_ACTIONS  # noqa: E402
from env_server.core import BoxPushCore  # noqa: E402
from env_server.effects import EffectSweep  # noqa: E402
from env_server.scenarios import build_layout, get_scenario  # noqa: E402
from env_server.state import EnvState  # noqa: E402
from learner.config import LossConfig, ModelConfig  # noqa: E402
from learner.policy import Policy  # noqa: E402
from learner.scoring_update import ScoringReplay, score_separation, scoring_step  # noqa: E402

WINDOW = 8
HIDDEN = ModelConfig().scoring_hidden


def random_windows(name: str, n_requests: int, seed: int = 0) -> tuple[BoxPushCore, list[ProbeRequest]]:
    """Windows of W states from one random-action rollout of a scenario (its layout built with ``seed``)."""
    scenario = get_scenario(name)
    core = BoxPushCore(build_layout(scenario, seed), n_envs=1, mode=scenario.mode, max_steps=10**6, seed=seed)
    rng = np.random.default_rng(seed)
    n = core.n_agents
    states, actions = [], []
    for _ in range(WINDOW + n_requests - 1):
        states.append(core.snapshot(0))
        actions.append(rng.integers(0, NUM_ACTIONS, size=n))
        core.step(actions[-1][None])
    hidden = np.zeros((n, HIDDEN), dtype=np.float32)
    requests = [ProbeRequest.from_states((0, 0, t + WINDOW - 1), states[t : t + WINDOW],
                                         np.stack(actions[t : t + WINDOW]), hidden) for t in range(n_requests)]
    return core, requests


def pushing_actions(state: EnvState, shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """int64 [N]: random actions, except that an agent next to a box pushes it (some way) with probability 0.7,
    so that the sweep below meets real pushes, pair pushes and conflicts."""
    box_id = np.full(shape, -1)
    for b in np.flatnonzero(~state.delivered):
        r, c = state.box_pos[b]
        box_id[r : r + 2, c : c + 2] = b
    n = state.agent_pos.shape[0]
    acts = rng.integers(0, NUM_ACTIONS, size=n)
    deltas = np.array(ACTION_DELTAS)
    for a in rng.permutation(np.arange(1, NUM_ACTIONS)):
        target = state.agent_pos.astype(np.int64) + deltas[a]
        pushes = (box_id[target[:, 0], target[:, 1]] >= 0) & (rng.random(n) < 0.7)
        acts = np.where(pushes, a, acts)
    return acts


def timed(fn: Callable[[], object], repeat: int) -> float:
    """Median seconds of ``repeat`` calls (after one warm-up call)."""
    fn()
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def labels_per_second() -> None:
    print("1. one ProbeWorker in-process, windows of 8 states from random rollouts (medians per request;")
    print("   step labels = the instantaneous labels of one state, observe = restore + observe of one state)")
    print(f"{'scenario':<22} {'agents':>6} {'ms/request':>10} {'labels/req':>10} {'labels/s':>10} "
          f"{'step labels ms':>14} {'observe ms':>10}")
    for name, n_requests in (("close-2b4a-30", 200), ("close-50b100a-100", 40), ("close-500b1000a-300", 8)):
        core, requests = random_windows(name, n_requests)
        worker = ProbeWorker(name, ProbeConfig(window=WINDOW))
        worker.compute(requests[0])  # load the kernels
        seconds, labels = [], []
        for request in requests:  # medians: robust to other processes' bursts on a shared machine
            start = time.perf_counter()
            labels.append(worker.compute(request).labels_computed)
            seconds.append(time.perf_counter() - start)
        per_request, per_labels = float(np.median(seconds)), float(np.median(labels))
        state, acts = requests[-1].state(0), requests[-1].joint_actions[0]
        step_ms = 1e3 * timed(lambda: worker.step_labels(state, acts), 5)
        observe_ms = 1e3 * timed(lambda: (core.restore(0, state), core.observe()), 5)
        print(f"{name:<22} {core.n_agents:>6} {1e3 * per_request:>10.2f} {per_labels:>10.0f} "
              f"{per_labels / per_request:>10.0f} {step_ms:>14.2f} {observe_ms:>10.2f}")


def local_vs_naive() -> None:
    print("\n2. one sweep at 1000 agents x 4 alternatives (close-500b1000a-300, a state of a random rollout,")
    print("   agents next to a box pushing it with probability 0.7)")
    core, requests = random_windows("close-500b1000a-300", 1)
    state = requests[0].state(WINDOW - 1)
    acts = pushing_actions(state, core.layout.walls.shape, np.random.default_rng(1))
    n = core.n_agents
    joint = np.repeat(acts[None], 4 * n + 1, axis=0)  # baseline + the 4 alternatives of every agent
    alternatives = (acts[:, None] + np.arange(1, NUM_ACTIONS)[None]) % NUM_ACTIONS  # [N, 4]
    joint[1 + np.arange(4 * n), np.repeat(np.arange(n), 4)] = alternatives.reshape(-1)
    local_s = timed(lambda: core.counterfactual(state, acts), 20)
    naive_s = timed(lambda: core.branch(state, joint), 2)
    sweep = EffectSweep(core.layout, core.mode)
    effects_s = timed(lambda: sweep.single(state, acts), 20)
    out = core.branch(state, joint)
    env = np.concatenate([out.box_pos.reshape(len(joint), -1), out.delivered], axis=1).astype(np.float64)
    naive = np.linalg.norm(env[1:] - env[0], axis=1).reshape(n, 4)
    local = core.counterfactual(state, acts)[np.arange(n)[:, None], alternatives]
    assert np.allclose(local, naive, atol=1e-6), "local and naive counterfactuals disagree"
    print(f"   local core.counterfactual   {1e3 * local_s:8.3f} ms")
    print(f"   naive core.branch (4N+1)    {1e3 * naive_s:8.1f} ms   ratio naive/local {naive_s / local_s:,.0f}x")
    print(f"   per-box EffectSweep.single  {1e3 * effects_s:8.3f} ms")
    print(f"   local == naive checked on all {4 * n} deviations ({int((local > 0).sum())} of them move a box)")


def rollout_rate(n_envs: int, steps: int) -> float:
    """Env steps per second of one policy-driven rollout worker on close-2b4a-30 (Policy.act + core.step)."""
    scenario = get_scenario("close-2b4a-30")
    core = BoxPushCore(build_layout(scenario, 0), n_envs=n_envs, mode=scenario.mode, seed=0, auto_reset=True)
    policy = Policy()
    hidden = policy.initial_hidden(n_envs, core.n_agents)
    start = 0.0
    for step in range(steps + 5):
        if step == 5:
            start = time.perf_counter()
        obs = core.observe()
        out = policy.act(obs.grid, obs.box_mask, core.state().agent_pos, hidden, with_values=False)
        core.step(out.actions)
        hidden = out.hidden
    return n_envs * steps / (time.perf_counter() - start)


def pool_lag() -> None:
    import ray

    config = ProbeConfig()
    env_rate = rollout_rate(n_envs=16, steps=60)
    rate = env_rate * config.request_fraction
    print(f"\n3. probe pool, local single-node Ray (2 CPUs), one probe actor; close-2b4a-30")
    print(f"   one rollout worker (16 copies, Policy.act): {env_rate:,.0f} env steps/s; at request_fraction "
          f"{config.request_fraction} that is {rate:.1f} requests/s")
    _, requests = random_windows("close-2b4a-30", 64)
    local_ray(2, log_to_driver=False)  # the service's local mode: loopback only, actors at niceness 0
    try:
        cls = probe_actor_class(num_cpus=1.0)
        pool = ProbePool(lambda slot: cls.remote("close-2b4a-30", config, seed=slot), config)  # one actor
        pool.submit(requests[0])
        # The first reply only arrives once the actor has started (its own process, numba load).
        deadline = time.perf_counter() + 120.0
        while not pool.poll(timeout=1.0):
            if time.perf_counter() > deadline:
                raise RuntimeError("the probe actor gave no reply within 120 s")
        capacity = pool.config.max_queued
        for label, per_s, seconds in (("default rate", rate, 6.0), ("saturated", None, 4.0)):
            before = pool.stats
            start = time.perf_counter()
            sent = 0
            lags = []
            while time.perf_counter() - start < seconds:
                if per_s is None:  # saturated: keep the queue full, without dropping
                    due = sent + capacity - pool.stats.queued
                else:
                    due = int((time.perf_counter() - start) * per_s) + 1
                while sent < due:
                    pool.submit(dataclasses.replace(requests[sent % len(requests)], created_at=time.time()))
                    sent += 1
                lags.extend(time.time() - b.created_at for b in pool.poll(timeout=0.02))
            while pool.stats.in_flight:
                lags.extend(time.time() - b.created_at for b in pool.poll(timeout=0.5))
            stats = pool.stats
            done = stats.completed - before.completed
            elapsed = time.perf_counter() - start
            print(f"   {label:<13} sent {sent:>6} ({sent / seconds:8.1f}/s)  "
                  f"labelled {done:>6} ({done / elapsed:7.1f}/s)  "
                  f"dropped {stats.dropped - before.dropped:>6}  lag mean {1e3 * np.mean(lags):7.1f} ms  "
                  f"p95 {1e3 * np.percentile(lags, 95):7.1f} ms")
        pool.close()
    finally:
        ray.shutdown()


def separation(train_seeds: int, steps: int) -> None:
    print(f"\n4. scoring nets after {steps} MSE steps (batches of 32 agents + 32 pairs) on the hand-made scenes")

    def replay(seeds: range) -> ScoringReplay:
        out = ScoringReplay(agent_capacity=8192, pair_capacity=8192, window=WINDOW)
        for scene in SCENES:
            worker = ProbeWorker(scene.layout, mode=scene.mode)
            for seed in seeds:
                states, actions = record_scene(scene, seed)
                for request in window_requests(states, actions, WINDOW, HIDDEN, worker_id=seed):
                    out.add(worker.compute(request))
        return out

    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    train = replay(range(train_seeds))
    held_out = replay(range(1000, 1004))
    evaluation = held_out.sample(len(held_out), held_out.n_pairs, rng)
    policy = Policy()
    before = score_separation(policy, evaluation)
    optimizer = torch.optim.Adam(list(policy.affect.parameters()) + list(policy.related.parameters()), lr=3e-3)
    start = time.perf_counter()
    for _ in range(steps):
        scoring_step(policy, optimizer, train.sample(32, 32, rng), LossConfig())
    elapsed = time.perf_counter() - start
    after = score_separation(policy, evaluation)
    print(f"   train: {len(train)} agent / {train.n_pairs} pair samples; "
          f"held out: {len(held_out)} / {held_out.n_pairs};"
          f" {1e3 * elapsed / steps:.1f} ms per step")
    print(f"   {'':<8} {'sigma at a box move (target 1)':>30} {'sigma never near one (0)':>25} "
          f"{'w partners (1)':>15} {'w unrelated (0)':>16}")
    for label, sep in (("before", before), ("after", after)):
        print(f"   {label:<8} {sep['sigma_labelled']:>30.3f} {sep['sigma_unlabelled']:>25.3f} "
              f"{sep['w_related']:>15.3f} {sep['w_unrelated']:>16.3f}")


def reach_cost(horizon: int) -> None:
    print(f"\n5. reach labels (probe.reach_horizon = {horizon}, actors/reach_labels.py) against none, side by side:")
    print("   the share of candidate pair-steps with a positive instantaneous related label, and ms per request")
    print(f"{'scenario':<22} {'agents':>6} {'positive, off':>13} {'positive, on':>12} {'ms/req off':>10} "
          f"{'ms/req on':>9} {'ratio':>6}")
    for name, n_requests in (("close-2b4a-14", 200), ("close-2b4a-30", 200), ("close-50b100a-100", 40)):
        _, requests = random_windows(name, n_requests)
        workers = [ProbeWorker(name, ProbeConfig(window=WINDOW, reach_horizon=h)) for h in (0, horizon)]
        positive, pairs, seconds = [0, 0], 0, [[], []]
        for request in requests:
            for k, worker in enumerate(workers):  # alternated per request: both see the same machine load
                start = time.perf_counter()
                worker.compute(request)
                seconds[k].append(time.perf_counter() - start)
            state, acts = request.state(WINDOW - 1), request.joint_actions[WINDOW - 1]
            for k, worker in enumerate(workers):
                related = worker.step_labels(state, acts).related
                positive[k] += int((related > 0).sum())
            pairs += int(related.shape[0])
        off, on = (1e3 * float(np.median(t[1:])) for t in seconds)
        share = [p / max(pairs, 1) for p in positive]
        print(f"{name:<22} {requests[0].n_agents:>6} {share[0]:>13.1%} {share[1]:>12.1%} {off:>10.2f} {on:>9.2f} "
              f"{on / off:>6.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skip-pool", action="store_true", help="skip the Ray pool measurement")
    parser.add_argument("--train-steps", type=int, default=400)
    parser.add_argument("--reach-horizon", type=int, default=4, help="probe.reach_horizon of section 5")
    args = parser.parse_args()
    torch.set_num_threads(1)  # tiny nets on a shared machine: one thread is faster and quieter
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, {platform.platform()}, "
          f"python {platform.python_version()}, torch {torch.__version__}; load average {os.getloadavg()[0]:.1f}\n")
    labels_per_second()
    local_vs_naive()
    if not args.skip_pool:
        pool_lag()
    separation(train_seeds=8, steps=args.train_steps)
    reach_cost(args.reach_horizon)
    print(f"\nload average at the end: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
