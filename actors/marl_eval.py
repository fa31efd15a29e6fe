"""The evaluation protocol of cooperative MARL over ``sosmarl compare``'s cell results (no training, no torch).

Gorsane et al. (NeurIPS 2022, "Towards a standardised performance evaluation protocol for cooperative
MARL"), as InstaDeep's marl-eval implements it on ``rliable`` (Agarwal et al., NeurIPS 2021): per
(scenario, algorithm) the final greedy success over the training seeds, summarised by its mean and its
interquartile mean (IQM, the mean of the middle 50% of runs: robust to an outlier seed, less noisy than
the median), with a 95% stratified-bootstrap interval of the IQM; and the *absolute metric*, the best
policy of each run re-evaluated with 10x the episodes (``actors.comparison.absolute_metric``), averaged
over the seeds. Writes

- ``OUT/summary.json``: one record per cell with ``algorithm``, ``scenario``, ``seeds``, ``mean``, ``iqm``,
  ``iqm_ci_low``, ``iqm_ci_high``, ``absolute`` (null where no run has one);
- ``OUT/marl_eval.json``: the raw data in marl-eval's layout, environment -> task -> algorithm -> run ->
  step (``step_<k>`` with ``step_count`` and ``success_rate`` [values], and ``absolute_metrics``), which
  ``marl_eval.utils.data_processing_utils.data_process_pipeline`` reads;
- ``OUT/performance_profile.png``: rliable's performance profile, the fraction of runs (all scenarios
  together) whose final success exceeds tau, per algorithm, with bootstrap bands.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from learner.checkpoint import atomic_write_bytes

ENVIRONMENT = "BoxPush"
"""The environment name of ``marl_eval.json`` (its tasks are the scenarios)."""
BOOTSTRAP_REPS = 2000
"""Bootstrap resamples of the IQM's interval (rliable's default is 50,000; 2,000 keep the tables quick and
move the bounds of a 3-5 seed interval by well under a percentage point)."""
METRIC = "success_rate"


def iqm(scores: np.ndarray) -> float:
    """Interquartile mean of ``scores`` [runs, tasks] (rliable's ``aggregate_iqm``: 25% trimmed from each end)."""
    from rliable import metrics

    return float(metrics.aggregate_iqm(scores))


@contextlib.contextmanager
def _global_numpy_seed(seed: int) -> Iterator[None]:
    """rliable's bootstraps draw their indices from numpy's global generator (its ``random_state`` argument
    does not reach them): seed it for reproducible intervals, and give the caller's state back after."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def iqm_interval(scores: np.ndarray, seed: int = 0, reps: int = BOOTSTRAP_REPS) -> tuple[float, float, float]:
    """IQM of ``scores`` [runs, tasks] and its 95% stratified-bootstrap interval (runs resampled per task)."""
    from rliable import library, metrics

    with _global_numpy_seed(seed):
        point, interval = library.get_interval_estimates(
            {"x": scores}, lambda s: np.array([metrics.aggregate_iqm(s)]), reps=reps)
    return float(point["x"][0]), float(interval["x"][0, 0]), float(interval["x"][1, 0])


def _by_cell(results: Sequence[dict[str, Any]]) -> dict[tuple[str, str], list[dict[str, Any]]]:
    cells: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in sorted(results, key=lambda r: (r["scenario"], r["algo"], r["seed"])):
        cells.setdefault((r["scenario"], r["algo"]), []).append(r)
    return cells


def summary(results: Sequence[dict[str, Any]], seed: int = 0) -> list[dict[str, Any]]:
    """One record per (scenario, algorithm) of the cell results (module docstring)."""
    out = []
    for (scenario, algo), runs in _by_cell(results).items():
        final = np.array([[float(r["eval"][METRIC])] for r in runs])  # [runs, 1]
        point, low, high = iqm_interval(final, seed)
        absolute = [float(r["absolute"][METRIC]) for r in runs if r.get("absolute")]
        out.append({"algorithm": algo, "scenario": scenario, "seeds": len(runs), "mean": float(final.mean()),
                    "iqm": point, "iqm_ci_low": low, "iqm_ci_high": high,
                    "absolute": float(np.mean(absolute)) if absolute else None, "absolute_seeds": len(absolute)})
    return out


def marl_eval_layout(results: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The cell results as marl-eval's raw-data dictionary (module docstring)."""
    tree: dict[str, Any] = {ENVIRONMENT: {}}
    for (scenario, algo), runs in _by_cell(results).items():
        algos = tree[ENVIRONMENT].setdefault(scenario, {})
        algos[algo] = {}
        for r in runs:
            evals = [e for e in r.get("evals", []) if e.get(METRIC) is not None]
            steps = {f"step_{k}": {"step_count": int(e["env_steps"]), METRIC: [float(e[METRIC])]}
                     for k, e in enumerate(evals)}
            steps[f"step_{len(evals)}"] = {"step_count": int(r.get("env_steps", 0)), METRIC: [float(r["eval"][METRIC])]}
            best = r.get("absolute") or r["eval"]  # without a re-evaluated best policy: the final policy
            steps["absolute_metrics"] = {METRIC: [float(best[METRIC])]}
            algos[algo][f"run_{r['seed']}"] = steps
    return tree


def write_marl_eval(out: Path, results: Sequence[dict[str, Any]], algo_order: Sequence[str] = ()) -> list[Path]:
    """``summary.json``, ``marl_eval.json`` and ``performance_profile.png`` under ``out``; the files written."""
    if not results:
        return []
    written = []
    for name, data in (("summary.json", summary(results)), ("marl_eval.json", marl_eval_layout(results))):
        path = out / name
        atomic_write_bytes(path, (json.dumps(data, indent=1) + "\n").encode())
        written.append(path)
    profile = performance_profile(out / "performance_profile.png", results, algo_order)
    return written + ([profile] if profile else [])


def performance_profile(path: Path, results: Sequence[dict[str, Any]], algo_order: Sequence[str] = ()) -> Path | None:
    """rliable's performance profile of the final success, one curve per algorithm over all its runs of every
    scenario (each scenario contributes its seeds' runs; scenarios with fewer seeds are cut to the fewest)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rliable import library, plot_utils

    cells = _by_cell(results)
    present = {algo for _, algo in cells}
    algos = [a for a in dict.fromkeys([*algo_order, *sorted(present)]) if a in present]
    scores = {}
    for algo in algos:
        columns = [[float(r["eval"][METRIC]) for r in runs] for (_, a), runs in cells.items() if a == algo]
        fewest = min(len(c) for c in columns)
        scores[algo] = np.array([c[:fewest] for c in columns]).T  # [runs, scenarios]
    taus = np.linspace(0.0, 1.0, 51)
    with _global_numpy_seed(0):
        profiles, bands = library.create_performance_profile(scores, taus, reps=BOOTSTRAP_REPS)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    plot_utils.plot_performance_profiles(profiles, taus, performance_profile_cis=bands, ax=ax,
                                         xlabel=r"final greedy success $\tau$",
                                         ylabel=r"fraction of runs with success > $\tau$")
    ax.legend([*scores], loc="upper right", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
