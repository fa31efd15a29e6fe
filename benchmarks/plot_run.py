"""Plot a run's learning curve: greedy success and reach rate against env steps and wall time.

    .venv/bin/python benchmarks/plot_run.py RUN_DIR OUT.png [--title TEXT]

Reads RUN_DIR/eval.jsonl (one record per greedy evaluation, written by
``sosmarl train``) and prints the curve as a table too.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--title", default="")
    args = parser.parse_args()
    rows = [json.loads(line) for line in (args.run_dir / "eval.jsonl").read_text().splitlines() if line.strip()]
    print(f"{'version':>7} {'env steps':>10} {'wall s':>7} {'success':>8} {'reach':>6}")
    for r in rows:
        print(f"{r['version']:>7} {r['env_steps']:>10} {r['wall_seconds']:>7.0f} {r['success_rate']:>8.2f} {r['reach_rate']:>6.2f}")
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
    for ax, key, label in ((axes[0], "env_steps", "environment steps"), (axes[1], "wall_seconds", "wall time (s)")):
        xs = [r[key] for r in rows]
        ax.plot(xs, [r["success_rate"] for r in rows], marker="o", label="greedy success")
        ax.plot(xs, [r["reach_rate"] for r in rows], marker="s", label="greedy reach rate")
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("rate (20 episodes)")
    axes[0].set_ylim(-0.05, 1.05)
    axes[1].legend(loc="lower right")
    fig.suptitle(args.title or args.run_dir.name)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
