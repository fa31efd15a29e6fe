"""Map statistics behind the defaults of ``env_server.maps`` and the registry's step limits.

Prints, for the machine it runs on:
1. for maze corridor widths 2..6: the fraction of box anchors (2x2 positions on
   floor) from which a box can be pushed to a goal, and the floor fraction;
2. for every registry scenario: floor cells, push distance from a random start
   anchor to the nearest goal (mean / 95th percentile / max), and build time.

Run: ``.venv/bin/python benchmarks/map_stats.py [--seeds 50]``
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

from env_server.constants import UNREACHABLE  # noqa: E402
from env_server.maps import place_goals, prim_maze  # noqa: E402
from env_server.potential import anchor_fits, box_potential  # noqa: E402
from env_server.scenarios import SCENARIOS, build_layout  # noqa: E402


def corridor_sweep(seeds: int) -> None:
    print("corridor width sweep (loop_fraction 0.25; mean over seeds, min in brackets)")
    print(f"{'map':>8} {'goals':>5} {'width':>5} {'anchors reaching a goal':>24} {'floor':>6}")
    for size, goals in ((30, 4), (100, 16)):
        for width in (2, 3, 4, 5, 6):
            reach, floor = [], []
            for seed in range(seeds):
                rng = np.random.default_rng(seed)
                walls = prim_maze(size, size, corridor_width=width, loop_fraction=0.25, rng=rng)
                cells = place_goals(walls, goals, rng)
                mask = np.zeros(walls.shape, dtype=bool)
                mask[cells[:, 0], cells[:, 1]] = True
                potential = box_potential(walls, mask)
                reach.append((potential < UNREACHABLE).sum() / anchor_fits(walls).sum())
                floor.append((~walls).mean())
            share = f"{np.mean(reach):>17.1%} ({np.min(reach):.1%})"
            print(f"{size}x{size:<5} {goals:>5} {width:>5} {share} {np.mean(floor):>6.1%}")


def registry_stats(seeds: int) -> None:
    print("\nregistry: push distance from a uniformly random start anchor to the nearest goal")
    print(f"{'scenario':<22} {'floor':>6} {'mean':>6} {'p95':>5} {'max':>5} {'T':>5} {'build ms':>9}")
    for scenario in SCENARIOS:
        build_layout(scenario, 0)  # compile / load the numba kernels outside the timing
        distances, times, floors = [], [], []
        for seed in range(seeds if scenario.height <= 35 else max(1, seeds // 10)):
            start = time.perf_counter()
            layout = build_layout(scenario, seed)
            times.append(time.perf_counter() - start)
            potential = box_potential(layout.walls, layout.goal_mask)
            distances.append(potential[(potential > 0) & (potential < UNREACHABLE)])
            floors.append(int((~layout.walls).sum()))
        d = np.concatenate(distances)
        print(
            f"{scenario.name:<22} {int(np.mean(floors)):>6} {d.mean():>6.1f} {np.percentile(d, 95):>5.0f} {d.max():>5} "
            f"{scenario.max_steps:>5} {1000 * np.median(times):>9.1f}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=50, help="maps per setting (a tenth of it for the large maps)")
    args = parser.parse_args()
    machine = platform.processor() or platform.machine()
    print(f"machine: {machine}, {os.cpu_count()} CPUs, python {platform.python_version()}")
    corridor_sweep(args.seeds)
    registry_stats(args.seeds)


if __name__ == "__main__":
    main()
