"""Agent-steps per CPU-second of our PettingZoo env at 1000 agents, from the checkout given (default: this one).

The loop of ``bench_env.py``'s ``run_our_pettingzoo`` alone (close-500b1000a-300, uniform random per-agent
dict actions, 3 s of CPU after 20 warm-up steps), so that two commits can be compared with nothing else in
the process:

    for i in 1 2 3 4 5; do for root in /path/to/before .; do
      NUMBA_NUM_THREADS=1 taskset -c 0 .venv/bin/python benchmarks/bench_pettingzoo.py $root; done; done
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np


def main() -> int:
    root = Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).resolve().parent.parent).resolve()
    sys.path.insert(0, str(root))
    from env_server.factory import make_env  # from that checkout

    env = make_env("close-500b1000a-300", seed=0)
    env.reset(seed=0)
    ring = np.random.default_rng(0).integers(0, 5, size=(64, len(env.possible_agents)))
    for i in range(20):
        env.step({a: int(ring[i % 64][j]) for j, a in enumerate(env.agents)})
    steps = agent_steps = 0
    start = time.process_time()
    while time.process_time() - start < 3.0:
        live = env.agents
        row = ring[steps % 64]
        env.step({a: int(row[j]) for j, a in enumerate(live)})
        if not env.agents:
            env.reset()
        agent_steps += len(live)
        steps += 1
    print(f"{root}: {agent_steps / (time.process_time() - start):,.0f} agent-steps per CPU-second")
    return 0


if __name__ == "__main__":
    sys.exit(main())
