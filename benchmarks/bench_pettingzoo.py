"""Agent-steps per CPU-second of our PettingZoo env at 1000 agents, from the checkout given (default: this one).

Runs that checkout's own ``benchmarks/bench_env.py: run_our_pettingzoo`` (close-500b1000a-300, uniform random
per-agent dict actions) for 3 s of CPU, after a short warm-up, with nothing else in the process, so that two commits can be compared
on that row alone:

    for i in 1 2 3 4 5; do for root in /path/to/before .; do
      NUMBA_NUM_THREADS=1 taskset -c 0 .venv/bin/python benchmarks/bench_pettingzoo.py $root; done; done
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np


def main() -> int:
    root = Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).resolve().parent.parent).resolve()
    spec = importlib.util.spec_from_file_location("bench_env", root / "benchmarks" / "bench_env.py")
    assert spec is not None and spec.loader is not None
    bench_env = importlib.util.module_from_spec(spec)
    sys.modules["bench_env"] = bench_env  # its dataclasses look their module up there
    spec.loader.exec_module(bench_env)  # puts ``root`` first on sys.path: the world comes from that checkout
    bench_env.run_our_pettingzoo(0.2, np.random.default_rng(1))  # warm-up: a new checkout compiles its kernels
    measure = bench_env.run_our_pettingzoo(3.0, np.random.default_rng(0))
    print(f"{root}: {measure.rate:,.0f} agent-steps per CPU-second")
    return 0


if __name__ == "__main__":
    sys.exit(main())
