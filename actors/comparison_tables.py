"""The tables and plots of ``sosmarl compare``, from the stored cell results alone (no training, no torch).

A cell result (``OUT/cells/<scenario>__<algo>__seed<k>.json``) holds the final greedy evaluation of one
trained run and its learning curve. Per (algorithm, scenario) the seeds give a mean and a 95% Student-t
interval of the mean; the tables follow the paper's layout: one row per algorithm, one column per
scenario, for the success rate (Tables I and II), the reach rate (Tables II and IV) and the steps to
finish (Table VI, over the finished evaluation episodes of each run).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

T_975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262, 10: 2.228,
         12: 2.179, 15: 2.131, 20: 2.086, 30: 2.042}
"""Two-sided 95% quantiles of Student's t by degrees of freedom (the normal 1.96 beyond 30)."""

METRICS = {
    "success": ("success_rate", "Success rate (paper Tables I and II, S-rate)", True),
    "reach": ("reach_rate", "Reach rate (paper Tables II and IV, R-rate)", True),
    "steps": ("mean_steps_to_finish", "Steps to finish, finished episodes (paper Table VI)", False),
}
"""table name -> (key in the evaluation summary, title, shown as a percentage)."""

PAPER_ROW_NAMES = {"sos": "SoS-MARL (auto)", "sos-single": "Single-group", "sos-random": "Rand-group",
                   "sos-none": "No-group", "mappo": "MAPPO", "ippo": "IPPO", "qmix": "QMIX", "vdn": "VDN"}


def t_quantile(dof: int) -> float:
    if dof <= 0:
        return float("nan")
    if dof in T_975:
        return T_975[dof]
    below = max(k for k in T_975 if k < dof)
    return T_975[below] if dof < 30 else 1.96


def mean_ci(values: Sequence[float]) -> tuple[float, float, float, int]:
    """Mean, 95% t-interval (lo, hi) of the mean over the finite values, and their count (nan without any)."""
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], np.float64)
    if x.size == 0:
        return float("nan"), float("nan"), float("nan"), 0
    mean = float(x.mean())
    if x.size == 1:
        return mean, mean, mean, 1
    half = t_quantile(x.size - 1) * float(x.std(ddof=1)) / math.sqrt(x.size)
    return mean, mean - half, mean + half, int(x.size)


def load_results(out: Path) -> list[dict[str, Any]]:
    """Every stored cell result under ``out/cells``, in name order."""
    return [json.loads(p.read_text()) for p in sorted((out / "cells").glob("*.json"))]


def _order(values: list[str], preferred: Sequence[str]) -> list[str]:
    """``values`` once each: those in ``preferred`` in its order, then the others sorted."""
    first = [v for v in dict.fromkeys(preferred) if v in values]
    return first + sorted(v for v in values if v not in first)


def aggregate(results: list[dict[str, Any]], metric: str) -> dict[tuple[str, str], tuple[float, float, float, int]]:
    """(algo, scenario) -> mean, lo, hi, seeds of ``metric`` (a key of the evaluation summary)."""
    groups: dict[tuple[str, str], list[float]] = {}
    for r in results:
        value = r["eval"].get(metric)
        groups.setdefault((r["algo"], r["scenario"]), []).append(float("nan") if value is None else float(value))
    return {key: mean_ci(values) for key, values in groups.items()}


def _cell_text(stats: tuple[float, float, float, int], percent: bool) -> str:
    mean, lo, hi, n = stats
    if n == 0:
        return "-"
    if percent:
        return f"{mean:.0%} [{max(lo, 0.0):.0%}, {min(hi, 1.0):.0%}]" if n > 1 else f"{mean:.0%}"
    return f"{mean:.1f} [{lo:.1f}, {hi:.1f}]" if n > 1 else f"{mean:.1f}"


def write_tables(out: Path, algo_order: Sequence[str] = tuple(PAPER_ROW_NAMES)) -> list[Path]:
    """Markdown and CSV tables of every metric from the stored results; returns the files written."""
    results = load_results(out)
    written: list[Path] = []
    if not results:
        return written
    algos = _order(sorted({r["algo"] for r in results}), algo_order)
    scenarios = _order(sorted({r["scenario"] for r in results}), [r["scenario"] for r in results])
    for name, (metric, title, percent) in METRICS.items():
        stats = aggregate(results, metric)
        md = [f"## {title}", "",
              "Mean over seeds, 95% Student-t interval of the mean in brackets; seeds per cell in the CSV.", "",
              "| algorithm | " + " | ".join(scenarios) + " |", "|---" * (len(scenarios) + 1) + "|"]
        rows = []
        for algo in algos:
            cells = [stats.get((algo, s), (float("nan"),) * 3 + (0,)) for s in scenarios]
            md.append(f"| {PAPER_ROW_NAMES.get(algo, algo)} | " + " | ".join(_cell_text(c, percent) for c in cells) + " |")
            for s, (mean, lo, hi, n) in zip(scenarios, cells, strict=True):
                rows.append({"algorithm": algo, "scenario": s, "metric": metric, "mean": mean, "ci95_lo": lo,
                             "ci95_hi": hi, "seeds": n})
        md_path, csv_path = out / f"table_{name}.md", out / f"table_{name}.csv"
        md_path.write_text("\n".join(md) + "\n")
        with csv_path.open("w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
        written += [md_path, csv_path]
    return written


def write_fixed_starts(out: Path, runs: int = 5, prefix: str = "arena-") -> list[Path]:
    """Table VI's layout for the hand-made arenas: the steps each algorithm takes to finish from each of the
    first ``runs`` fixed evaluation starts (run-k = evaluation episode k, the same start for every algorithm
    and seed), mean over the seeds that finished it ("-" when none did, the finishing seeds in brackets when
    not all), and their average over every finished (start, seed)."""
    results = [r for r in load_results(out) if r["scenario"].startswith(prefix) and r.get("episodes")]
    written = []
    for scenario in sorted({r["scenario"] for r in results}):
        cells = [r for r in results if r["scenario"] == scenario]
        n = min(runs, min(len(r["episodes"]["length"]) for r in cells))
        md = [f"## Steps to finish {scenario} from fixed starts (paper Table VI)", "",
              "Mean over the seeds that finished; the number of finishing seeds in brackets when not all.", "",
              "| algorithm | " + " | ".join(f"run-{k + 1}" for k in range(n)) + " | AVG |", "|---" * (n + 2) + "|"]
        for algo in _order(sorted({r["algo"] for r in cells}), tuple(PAPER_ROW_NAMES)):
            mine = [r["episodes"] for r in cells if r["algo"] == algo]
            texts, finished_all = [], []
            for k in range(n):
                done = [float(e["length"][k]) for e in mine if e["success"][k]]
                finished_all += done
                note = "" if len(done) == len(mine) else f" ({len(done)}/{len(mine)})"
                texts.append(f"{np.mean(done):.1f}{note}" if done else "-")
            avg = f"{np.mean(finished_all):.1f}" if finished_all else "-"
            md.append(f"| {PAPER_ROW_NAMES.get(algo, algo)} | " + " | ".join(texts) + f" | {avg} |")
        path = out / f"table_fixed_starts_{scenario}.md"
        path.write_text("\n".join(md) + "\n")
        written.append(path)
    return written


def seed_band(curves: Sequence[np.ndarray], points: int = 50) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                                         np.ndarray] | None:
    """Each seed's curve (``[K, 2]`` rows of x, y, x ascending) interpolated onto a common grid up to the
    shortest curve's end: (grid, mean, min, max) over seeds, each ``[points]``; None when no curve has x > 0."""
    curves = [c for c in curves if len(c)]
    if not curves:
        return None
    end = min(float(c[-1, 0]) for c in curves)
    if end <= 0:
        return None
    grid = np.linspace(0.0, end, points)
    ys = np.stack([np.interp(grid, c[:, 0], c[:, 1]) for c in curves])  # [seeds, points]
    return grid, ys.mean(0), ys.min(0), ys.max(0)


def _eval_curve(record: dict[str, Any]) -> np.ndarray:
    """A cell's periodic greedy evaluations as ``[K, 2]`` rows of (env steps, success rate)."""
    rows = [(e["env_steps"], e["success_rate"]) for e in record.get("evals") or []
            if e.get("env_steps") is not None and e.get("success_rate") is not None]
    return np.asarray(rows, np.float64).reshape(-1, 2)


def write_curves(out: Path, algo_order: Sequence[str] = tuple(PAPER_ROW_NAMES), points: int = 50) -> list[Path]:
    """One PNG per scenario, one band per algorithm (mean over seeds, shaded min..max) against env steps: the
    training success rate (last 100 episodes, the curriculum's starts) and, where the cells evaluated more
    than once, the greedy success of the periodic evaluations on the scenario's own starts."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    results = load_results(out)
    written = []
    for scenario in sorted({r["scenario"] for r in results}):
        cells = [r for r in results if r["scenario"] == scenario]
        with_evals = any(len(_eval_curve(r)) > 1 for r in cells)
        fig, axes = plt.subplots(1, 2 if with_evals else 1, figsize=(11 if with_evals else 6, 4), squeeze=False)
        panels = [(axes[0, 0], "training success rate (last 100 episodes)",
                   lambda r: np.asarray(r.get("curve") or [], np.float64).reshape(-1, 4)[:, :2])]
        if with_evals:
            panels.append((axes[0, 1], "greedy evaluation success (scenario's starts)", _eval_curve))
        for ax, ylabel, curve_of in panels:
            for algo in _order(sorted({r["algo"] for r in cells}), algo_order):
                curves = [curve_of(r) for r in cells if r["algo"] == algo]
                band = seed_band(curves, points)
                if band is None:
                    continue
                grid, mean, lo, hi = band
                ax.plot(grid, mean, label=f"{PAPER_ROW_NAMES.get(algo, algo)} ({len(curves)} seeds)")
                ax.fill_between(grid, lo, hi, alpha=0.2)
            ax.set_xlabel("environment steps")
            ax.set_ylabel(ylabel)
            ax.set_title(scenario)
            ax.set_ylim(-0.02, 1.02)
            ax.legend(fontsize=7)
        fig.tight_layout()
        path = out / f"curves_{scenario}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)
    return written
