"""Speed of the box-pushing world on one core (docs/ENVIRONMENT.md, "Speed").

Measures, in one run, on one pinned CPU:

1. agent-steps per second of ``BoxPushCore`` including observations (step +
   observe into a preallocated buffer, auto-reset on), with uniform random
   actions and with a push-heavy scripted policy, at the three scales of
   issue 2 (the registry's ``close-2b4a-30`` maze x 256 copies,
   ``close-50b100a-100`` x 16, ``close-500b1000a-300`` x 1);
2. the local counterfactual sweep of one 1000-agent state (every agent x its
   4 alternative actions) against the naive way (stepping a full copy of the
   world 4N times with ``branch``), asserting that both agree;
3. magent2's battle at about 1000 agents through its PettingZoo parallel API
   and through its raw C++ ``GridWorld`` (step + observations of every
   group), against our PettingZoo env and our core at 1000 agents.

The scripted policy (``scripted_actions``) reads each agent's observation:
when it sees a box with a best next anchor it walks to the nearer of the two
pusher cells behind the box and pushes towards that anchor; 10% of actions
(and agents that see no box) are uniform random. Its own time is not counted.

Run: ``NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_env.py``
(``--quick`` for a short smoke run).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from env_server.constants import NUM_ACTIONS  # noqa: E402
from env_server.core import BoxPushCore  # noqa: E402
from env_server.factory import make_env  # noqa: E402
from env_server.scenarios import build_layout, get_scenario  # noqa: E402
from env_server.state import EnvState, Observation  # noqa: E402

SCALES = (("close-2b4a-30", 256), ("close-50b100a-100", 16), ("close-500b1000a-300", 1))
"""(scenario, copies E) of the three speed targets."""
CF_SCENARIO = "close-500b1000a-300"
MAGENT_MAP_SIZE = 112
"""battle_v4 map side giving about 1000 agents (2 x 502 at the start)."""


@dataclass(frozen=True)
class Measure:
    """One timed run."""

    label: str
    """What ran."""
    agent_steps: int
    """Agent-steps taken in the timed part."""
    seconds: float
    """Wall time of the timed part."""
    cpu_seconds: float
    """CPU time of this process in the timed part (the machine is shared: wall time includes waiting for a core)."""
    note: str = ""
    """Extra figures (pushes, box moves)."""

    @property
    def rate(self) -> float:
        """Agent-steps per CPU-second: the per-core rate."""
        return self.agent_steps / self.cpu_seconds

    @property
    def wall_rate(self) -> float:
        return self.agent_steps / self.seconds


class Clock:
    """Accumulates wall and process CPU time of the timed sections."""

    def __init__(self) -> None:
        self.wall = 0.0
        self.cpu = 0.0
        self._start = (0.0, 0.0)

    def __enter__(self) -> Clock:
        self._start = (time.perf_counter(), time.process_time())
        return self

    def __exit__(self, *exc: object) -> None:
        self.wall += time.perf_counter() - self._start[0]
        self.cpu += time.process_time() - self._start[1]


# ---------------------------------------------------------------------- scripted policy


@numba.njit(cache=True)
def scripted_actions(grid: np.ndarray, box_mask: np.ndarray, noise: np.ndarray, random_acts: np.ndarray,
                     out: np.ndarray) -> int:
    """Push-heavy actions int8 [E, N] from observations grid [E, N, C, 11, 11]; returns the push attempts.

    noise float [E, N] uniform, random_acts int8 [E, N] uniform actions."""
    pushes = 0
    for e in range(grid.shape[0]):
        for i in range(grid.shape[1]):
            out[e, i] = random_acts[e, i]
            if noise[e, i] < 0.1 or not box_mask[e, i, 0]:
                continue
            top, left, btop, bleft = -1, -1, -1, -1
            for y in range(11):
                for x in range(11):
                    if top < 0 and grid[e, i, 3, y, x]:
                        top, left = y, x
                    if btop < 0 and grid[e, i, 4, y, x]:
                        btop, bleft = y, x
            if btop < 0:
                continue
            dr, dc = btop - top, bleft - left
            if dr == 1:
                cells = ((top - 1, left), (top - 1, left + 1))
                push = 2
            elif dr == -1:
                cells = ((top + 2, left), (top + 2, left + 1))
                push = 1
            elif dc == 1:
                cells = ((top, left - 1), (top + 1, left - 1))
                push = 4
            else:
                cells = ((top, left + 2), (top + 1, left + 2))
                push = 3
            best_d = 1 << 30
            ty, tx = 0, 0
            for cy, cx in cells:
                d = abs(cy - 5) + abs(cx - 5)
                if d < best_d:
                    best_d, ty, tx = d, cy, cx
            if best_d == 0:
                out[e, i] = push
                pushes += 1
                continue
            # one step towards (ty, tx), never into the box itself
            vert = 2 if ty > 5 else 1
            horiz = 4 if tx > 5 else 3
            first, second = (vert, horiz) if abs(ty - 5) >= abs(tx - 5) else (horiz, vert)
            for a in (first, second):
                ny = 5 + (1 if a == 2 else -1 if a == 1 else 0)
                nx = 5 + (1 if a == 4 else -1 if a == 3 else 0)
                if (a <= 2 and ty == 5) or (a >= 3 and tx == 5):
                    continue
                if not (top <= ny <= top + 1 and left <= nx <= left + 1):
                    out[e, i] = a
                    break
    return pushes


@numba.njit(cache=True)
def count_pushes(grid: np.ndarray, actions: np.ndarray) -> int:
    """Push attempts: actions int8 [E, N] whose target cell lies in an observed box footprint."""
    pushes = 0
    n_slots = (grid.shape[2] - 3) // 2
    for e in range(grid.shape[0]):
        for i in range(grid.shape[1]):
            a = actions[e, i]
            if a == 0:
                continue
            y = 5 + (1 if a == 2 else -1 if a == 1 else 0)
            x = 5 + (1 if a == 4 else -1 if a == 3 else 0)
            for s in range(n_slots):
                if grid[e, i, 3 + 2 * s, y, x]:
                    pushes += 1
                    break
    return pushes


# ---------------------------------------------------------------------- our world


def make_core(name: str, n_envs: int) -> BoxPushCore:
    scenario = get_scenario(name)
    layout = build_layout(scenario, seed=0)
    return BoxPushCore(layout, n_envs=n_envs, mode=scenario.mode, max_steps=scenario.max_steps, seed=0, auto_reset=True)


def run_core(core: BoxPushCore, policy: str, min_seconds: float, rng: np.random.Generator) -> Measure:
    """Step + observe until min_seconds of world time have passed; the policy's time is not counted."""
    e, n = core.n_envs, core.n_agents
    obs = core.observe()
    buffer = Observation(grid=np.empty_like(obs.grid), box_mask=np.empty_like(obs.box_mask))
    acts = np.zeros((e, n), dtype=np.int8)
    ring = rng.integers(0, NUM_ACTIONS, size=(64, e, n)).astype(np.int8)
    noise = rng.random((64, e, n))
    clock = Clock()
    steps = pushes = box_moves = 0
    while clock.cpu < min_seconds or steps < 20:
        k = steps % 64
        if policy == "random":
            acts = ring[k]
            pushes += count_pushes(obs.grid, acts)
        else:
            pushes += scripted_actions(obs.grid, obs.box_mask, noise[k], ring[k], acts)
        before = core.state().box_pos if steps % 16 == 0 else None
        with clock:
            result = core.step(acts)
            obs = core.observe(out=buffer)
        if before is not None:  # sampled every 16th step, in the copies that did not just restart
            kept = ~(result.terminated | result.truncated)
            box_moves += int((core.state().box_pos != before).any(-1)[kept].sum()) * 16
        steps += 1
    agent_steps = steps * e * n
    note = (f"push attempts {pushes / agent_steps:.1%} of agent-steps, "
            f"~{1000 * box_moves / agent_steps:.1f} box moves / 1k agent-steps")
    return Measure(f"core {core.layout.height}x{core.layout.width} N={n} M={core.n_boxes} E={e} {policy}",
                   agent_steps, clock.wall, clock.cpu, note)


def run_our_pettingzoo(min_seconds: float, rng: np.random.Generator) -> Measure:
    env = make_env(CF_SCENARIO, seed=0)
    env.reset(seed=0)
    names = env.possible_agents
    ring = rng.integers(0, NUM_ACTIONS, size=(64, len(names)))
    agent_steps = steps = 0
    clock = Clock()
    while clock.cpu < min_seconds or steps < 10:
        live = env.agents
        row = ring[steps % 64]
        with clock:
            env.step({a: int(row[j]) for j, a in enumerate(live)})
        if not env.agents:
            env.reset()
        agent_steps += len(live)
        steps += 1
    return Measure(f"ours PettingZoo {CF_SCENARIO} random", agent_steps, clock.wall, clock.cpu)


def scripted_state(core: BoxPushCore, rng: np.random.Generator, steps: int) -> tuple[EnvState, np.ndarray]:
    """A state after some scripted steps (agents gathered at boxes) and the scripted joint action there."""
    e, n = core.n_envs, core.n_agents
    acts = np.zeros((e, n), dtype=np.int8)
    for _ in range(steps):
        obs = core.observe()
        scripted_actions(obs.grid, obs.box_mask, rng.random((e, n)), rng.integers(0, 5, (e, n)).astype(np.int8), acts)
        core.step(acts)
    obs = core.observe()
    scripted_actions(obs.grid, obs.box_mask, rng.random((e, n)), rng.integers(0, 5, (e, n)).astype(np.int8), acts)
    return core.snapshot(0), acts[0].copy()


def naive_counterfactual(core: BoxPushCore, state: EnvState, joint: np.ndarray) -> np.ndarray:
    """float [N, 5] by copying and stepping the whole world for every (agent, alternative)."""
    n = len(joint)
    rows = np.repeat(joint[None], 1 + n * (NUM_ACTIONS - 1), axis=0)
    agent = np.repeat(np.arange(n), NUM_ACTIONS - 1)
    alt = (joint[agent, None] + np.arange(1, NUM_ACTIONS)[None, :]) % NUM_ACTIONS  # the 4 other actions
    rows[1 + np.arange(len(agent)), agent] = alt[np.arange(len(agent)), np.tile(np.arange(NUM_ACTIONS - 1), n)]
    out = core.branch(state, rows)
    env_vec = np.concatenate([out.box_pos.reshape(len(rows), -1), out.delivered], axis=1).astype(np.float64)
    dist = np.linalg.norm(env_vec[1:] - env_vec[0], axis=1)
    result = np.zeros((n, NUM_ACTIONS))
    result[agent, rows[1 + np.arange(len(agent)), agent]] = dist
    return result


def timed(fn: Callable[[], object], repeats: int) -> float:
    """Median CPU seconds of fn() over repeats calls."""
    times = []
    for _ in range(repeats):
        t0 = time.process_time()
        fn()
        times.append(time.process_time() - t0)
    return float(np.median(times))


# ---------------------------------------------------------------------- magent2


def run_magent_pettingzoo(min_seconds: float, rng: np.random.Generator) -> Measure:
    from magent2.environments import battle_v4

    env = battle_v4.parallel_env(map_size=MAGENT_MAP_SIZE, max_cycles=100_000)
    env.reset(seed=0)
    n_actions = env.action_space(env.agents[0]).n
    agent_steps = steps = 0
    clock = Clock()
    while clock.cpu < min_seconds or steps < 10:
        live = env.agents
        acts = rng.integers(0, n_actions, size=len(live))
        with clock:
            env.step({a: int(acts[j]) for j, a in enumerate(live)})
        agent_steps += len(live)
        steps += 1
        if len(env.agents) < 500:  # battles thin out: start again near 1000 agents
            env.reset(seed=steps)
    return Measure(f"magent2 battle_v4 map {MAGENT_MAP_SIZE} PettingZoo random", agent_steps, clock.wall, clock.cpu,
                   f"{agent_steps / steps:.0f} agents on average")


def run_magent_raw(min_seconds: float, rng: np.random.Generator) -> Measure:
    from magent2.environments import battle_v4

    env = battle_v4.parallel_env(map_size=MAGENT_MAP_SIZE, max_cycles=100_000)
    env.reset(seed=0)
    world = env.unwrapped.env  # magent2.gridworld.GridWorld
    handles = world.get_handles()
    n_actions = env.action_space(env.agents[0]).n
    agent_steps = steps = 0
    clock = Clock()
    while clock.cpu < min_seconds or steps < 10:
        counts = [world.get_num(h) for h in handles]
        acts = [rng.integers(0, n_actions, size=count).astype(np.int32) for count in counts]
        with clock:
            for h, a in zip(handles, acts):
                world.set_action(h, a)
            world.step()
            for h in handles:
                world.get_observation(h)
                world.get_reward(h)
            world.clear_dead()
        live = sum(counts)
        agent_steps += live
        steps += 1
        if live < 500:
            env.reset(seed=steps)
    return Measure(f"magent2 battle_v4 map {MAGENT_MAP_SIZE} raw GridWorld step+obs", agent_steps,
                   clock.wall, clock.cpu, f"{agent_steps / steps:.0f} agents on average")


# ---------------------------------------------------------------------- main


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo where there is one, else platform.processor()."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short runs (a smoke test, not figures)")
    parser.add_argument("--cpu", type=int, default=None, help="CPU to pin to (default: the first allowed)")
    args = parser.parse_args()
    seconds = 0.3 if args.quick else 2.0
    cpu = min(os.sched_getaffinity(0)) if args.cpu is None else args.cpu
    os.sched_setaffinity(0, {cpu})  # one core for us and for magent2's threads
    rng = np.random.default_rng(0)

    print(f"machine: {cpu_model()}, platform.processor() {platform.processor()!r}, {os.cpu_count()} CPUs, "
          f"pinned to CPU {cpu}; "
          f"python {platform.python_version()}, numba {numba.__version__}, numpy {np.__version__}, "
          f"NUMBA_NUM_THREADS={os.environ.get('NUMBA_NUM_THREADS', 'unset')}, "
          f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}")
    results: list[Measure] = []
    for name, n_envs in SCALES:
        for policy in ("random", "scripted"):
            core = make_core(name, n_envs)
            run_core(core, policy, 0.1, rng)  # compile / warm caches
            results.append(run_core(core, policy, seconds, rng))

    core = make_core(CF_SCENARIO, 1)
    state, joint = scripted_state(core, np.random.default_rng(1), 30 if args.quick else 200)
    local = core.counterfactual(state, joint)
    naive = naive_counterfactual(core, state, joint)
    if not np.allclose(local, naive, atol=1e-6):
        raise SystemExit("local counterfactual differs from the naive one")
    t_local = timed(lambda: core.counterfactual(state, joint), 5 if args.quick else 50)
    t_naive = timed(lambda: naive_counterfactual(core, state, joint), 1 if args.quick else 3)
    d = np.abs(state.agent_pos[:, None, :].astype(int) - state.agent_pos[None, :, :]).max(-1)
    pairs = np.argwhere(np.triu(d <= 2, 1))
    t_pairs = timed(lambda: core.counterfactual_pairs(state, joint, pairs), 5 if args.quick else 20)

    our_pz = run_our_pettingzoo(seconds, rng)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    mag_pz = run_magent_pettingzoo(seconds, rng)
    mag_raw = run_magent_raw(seconds, rng)
    results += [our_pz, mag_pz, mag_raw]
    load = os.getloadavg()[0]

    width = max(len(m.label) for m in results)
    print(f"\nload average during the run: {load:.1f} on {os.cpu_count()} CPUs")
    print(f"{'run':<{width}}  {'per CPU-second':>14}  {'per wall-second':>15}  notes")
    for m in results:
        print(f"{m.label:<{width}}  {m.rate:>14,.0f}  {m.wall_rate:>15,.0f}  {m.note}")
    core_1000 = [m for m in results if m.label.startswith("core 300x300") and m.label.endswith("random")][0]
    print(f"\nratio ours PettingZoo / magent2 PettingZoo: {our_pz.rate / mag_pz.rate:.2f}")
    print(f"ratio ours core (1000 agents, random) / magent2 raw core: {core_1000.rate / mag_raw.rate:.2f}")
    print(f"\ncounterfactual sweep, {core.n_agents} agents x 4 alternatives, {int((local > 0).sum())} non-zero deltas:")
    print(f"  local {t_local * 1e3:.3f} ms, naive (branch of {core.n_agents * 4 + 1} full copies) "
          f"{t_naive * 1e3:.1f} ms, ratio {t_naive / t_local:,.0f}x; equal: yes")
    print(f"  joint deviations of {len(pairs)} neighbour pairs x 25: {t_pairs * 1e3:.3f} ms")


if __name__ == "__main__":
    main()
