"""The cost of the far-box observation (``model.far_boxes``, issue 24) next to the window-only one, in one run.

For each scale it times ``observe(out=buffer)`` of two cores on the same states, one with ``far_boxes`` and
one without, in interleaved rounds (the median of each, and their ratio: the 2-core machine is shared), after
stepping both with the same random actions so that the states are typical mid-episode ones.

Run: ``NUMBA_NUM_THREADS=1 .venv/bin/python benchmarks/bench_observe.py [--rounds 30]``
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from env_server.core import BoxPushCore  # noqa: E402
from env_server.scenarios import build_layout, get_scenario  # noqa: E402

SCALES = (("close-2b4a-14", 64), ("close-2b4a-30", 64), ("close-4b8a-30", 64), ("close-50b100a-100", 16),
          ("close-500b1000a-300", 1))


def _cores(name: str, n_envs: int) -> tuple[BoxPushCore, BoxPushCore]:
    scenario = get_scenario(name)
    layout = build_layout(scenario, 0)
    return tuple(BoxPushCore(layout, n_envs=n_envs, mode=scenario.mode, max_steps=scenario.max_steps, seed=0,
                             auto_reset=True, far_boxes=far) for far in (False, True))  # type: ignore[return-value]


def _seconds_per_call(core: BoxPushCore, repeats: int) -> float:
    buffer = core.observe()
    start = time.perf_counter()
    for _ in range(repeats):
        core.observe(out=buffer)
    return (time.perf_counter() - start) / repeats


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=30, help="interleaved timing rounds per scale")
    args = parser.parse_args()
    print(f"machine: {platform.machine()} {platform.processor()!r}, {os.cpu_count()} CPUs, "
          f"load average {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"{'scenario':<22}{'copies':>7}{'agents':>8}{'window us':>11}{'far us':>9}{'far/window':>11}"
          f"{'slots filled (window -> far)':>31}")
    rng = np.random.default_rng(0)
    for name, n_envs in SCALES:
        window, far = _cores(name, n_envs)
        for _ in range(20):  # the same random walk in both: mid-episode states
            actions = rng.integers(0, 5, (n_envs, window.n_agents))
            window.step(actions)
            far.step(actions)
        repeats = max(1, 20_000 // (n_envs * window.n_agents))
        times: dict[bool, list[float]] = {False: [], True: []}
        for core in (window, far):
            _seconds_per_call(core, 2)  # numba compilation and caches
        for _ in range(args.rounds):
            for flag, core in ((False, window), (True, far)):
                times[flag].append(_seconds_per_call(core, repeats))
        w_us, f_us = (1e6 * float(np.median(times[flag])) for flag in (False, True))
        filled = (window.observe().box_mask.mean(), far.observe().box_mask.mean())
        print(f"{name:<22}{n_envs:>7}{window.n_agents:>8}{w_us:>11.1f}{f_us:>9.1f}{f_us / w_us:>10.2f}x"
              f"{filled[0]:>20.2f} -> {filled[1]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
