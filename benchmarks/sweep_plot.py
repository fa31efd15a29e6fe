"""A sweep's trials against one searched key: each trial's final metric (and its best) over the key's value.

    .venv/bin/python benchmarks/sweep_plot.py SWEEP_OUT/results.json KEY OUT.png [--log] [--color KEY2]

Reads the results file `sosmarl sweep` writes (actors.sweep_results); a trial ASHA stopped is drawn hollow.
Prints the points it draws.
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
    parser.add_argument("results", type=Path)
    parser.add_argument("key", help="a searched run-config key, e.g. loss.entropy_coef")
    parser.add_argument("out", type=Path)
    parser.add_argument("--log", action="store_true", help="logarithmic x axis")
    parser.add_argument("--color", default="", help="a second searched key, shown as the points' colour")
    args = parser.parse_args()
    data = json.loads(args.results.read_text())
    trials = data["trials"]
    missing = [t["trial"] for t in trials if args.key not in t["params"]]
    if missing or (args.color and any(args.color not in t["params"] for t in trials)):
        parser.error(f"the trials of {args.results} were not searched over {args.key!r} / {args.color!r}; "
                     f"searched: {', '.join(trials[0]['params'])}")
    fig, ax = plt.subplots(figsize=(6, 3.8))
    xs = [float(t["params"][args.key]) for t in trials]
    colours = [float(t["params"][args.color]) for t in trials] if args.color else None
    finished = [t["status"] == "finished" for t in trials]
    print(f"{'trial':>12} {args.key:>22} {'final':>6} {'best':>6} status")
    for t, x in zip(trials, xs, strict=True):
        print(f"{t['trial']:>12} {x:>22.5g} {t['final']:>6.2f} {t['best']:>6.2f} {t['status']}")
    for done, marker_face in ((True, None), (False, "none")):
        pick = [i for i, f in enumerate(finished) if f == done]
        if not pick:
            continue
        scatter = ax.scatter([xs[i] for i in pick], [trials[i]["final"] for i in pick],
                             c=None if colours is None else [colours[i] for i in pick], cmap="viridis",
                             vmin=None if colours is None else min(colours),
                             vmax=None if colours is None else max(colours),
                             s=40, label="finished" if done else "stopped by ASHA",
                             **({"facecolors": "none", "edgecolors": "k"} if marker_face == "none" else {}))
        if colours is not None and done:
            fig.colorbar(scatter, ax=ax, label=args.color)
    if args.log:
        ax.set_xscale("log")
    ax.set_xlabel(args.key)
    ax.set_ylabel(f"final {data['metric']} at {data['budget_steps']:,} env steps")
    ax.set_ylim(-0.05, 1.05)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
