"""Plot runs' learning curves: greedy success against env steps and wall time, one line per run.

    .venv/bin/python benchmarks/plot_run.py RUN_DIR [RUN_DIR ...] OUT.png [--title TEXT]

Reads each RUN_DIR/eval.jsonl (one record per periodic greedy evaluation, written by ``sosmarl train``)
and prints each curve as a table too. With one run the reach rate is drawn beside the success rate.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def _rows(run_dir: Path) -> list[dict[str, float]]:
    return [json.loads(line) for line in (run_dir / "eval.jsonl").read_text().splitlines() if line.strip()]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("paths", type=Path, nargs="+", help="run directories, then the output .png")
    parser.add_argument("--title", default="")
    args = parser.parse_args()
    if len(args.paths) < 2 or args.paths[-1].suffix != ".png":
        parser.error("give one or more run directories and then the output .png")
    *runs, out = args.paths
    names = [r.name for r in runs]
    # Runs of several folders with the same names (OUT_A/seed1, OUT_B/seed1): label them by folder, and give
    # each folder one colour.
    by_folder = len(set(names)) < len(names)
    folders = list(dict.fromkeys(r.parent.name for r in runs))
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
    episodes = set()
    for run_dir in runs:
        rows = _rows(run_dir)
        episodes.update(int(r["episodes"]) for r in rows)
        print(f"{run_dir}\n{'version':>7} {'env steps':>10} {'wall s':>7} {'success':>8} {'reach':>6}")
        for r in rows:
            print(f"{r['version']:>7} {r['env_steps']:>10} {r['wall_seconds']:>7.0f} {r['success_rate']:>8.2f} "
                  f"{r['reach_rate']:>6.2f}")
        for ax, key in ((axes[0], "env_steps"), (axes[1], "wall_seconds")):
            xs = [r[key] for r in rows]
            name = (f"{run_dir.parent.name}/{run_dir.name}" if by_folder else run_dir.name) if len(runs) > 1 \
                else "greedy success"
            style = {"color": f"C{folders.index(run_dir.parent.name)}"} if by_folder else {}
            ax.plot(xs, [r["success_rate"] for r in rows], marker="o", markersize=3, label=name, **style)
            if len(runs) == 1:
                ax.plot(xs, [r["reach_rate"] for r in rows], marker="s", markersize=3, label="greedy reach rate")
    for ax, label in ((axes[0], "environment steps"), (axes[1], "wall time (s)")):
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel(f"greedy rate ({'/'.join(str(e) for e in sorted(episodes))} episodes)")
    axes[0].set_ylim(-0.05, 1.05)
    axes[1].legend(loc="upper left", fontsize=8)
    fig.suptitle(args.title or ", ".join(folders if by_folder else names))
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
