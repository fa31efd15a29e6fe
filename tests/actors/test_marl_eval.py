"""The MARL evaluation protocol over compare's cell results: IQM against a slow reference, its bootstrap
interval, the summary and marl-eval layouts, the performance profile."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from actors.marl_eval import iqm, iqm_interval, marl_eval_layout, summary, write_marl_eval


def _iqm_reference(values: list[float]) -> float:
    """Sort, drop the lowest and the highest quarter, average the rest (runs a multiple of 4)."""
    x = sorted(values)
    q = len(x) // 4
    return float(np.mean(x[q:len(x) - q]))


def _result(scenario: str, algo: str, seed: int, success: float, absolute: float | None = None) -> dict[str, Any]:
    record: dict[str, Any] = {
        "scenario": scenario, "algo": algo, "seed": seed, "env_steps": 1000,
        "eval": {"success_rate": success, "reach_rate": success},
        "evals": [{"env_steps": 500, "success_rate": success / 2, "wall_seconds": 1.0, "reach_rate": 0.0}]}
    if absolute is not None:
        record["absolute"] = {"success_rate": absolute, "episodes": 1000}
    return record


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_iqm_matches_the_trimmed_mean_reference(seed: int) -> None:
    values = list(np.random.default_rng(seed).random(8))
    assert iqm(np.array(values)[:, None]) == pytest.approx(_iqm_reference(values))


def test_the_iqm_interval_holds_the_point_and_is_reproducible() -> None:
    scores = np.array([[0.1], [0.5], [0.6], [0.9], [0.0]])
    point, low, high = iqm_interval(scores, seed=3)
    assert low <= point <= high and 0.0 <= low < high <= 1.0
    assert iqm_interval(scores, seed=3) == (point, low, high)
    assert iqm_interval(np.full((4, 1), 0.25)) == (0.25, 0.25, 0.25)  # no spread, no interval


def test_summary_and_marl_eval_layout() -> None:
    results = [_result("room", "sos", k, s, a) for k, (s, a) in enumerate([(0.2, 0.4), (0.6, 0.8), (0.4, None)])]
    results.append(_result("room", "mappo", 0, 0.0))
    rows = {r["algorithm"]: r for r in summary(results)}
    sos = rows["sos"]
    assert sos["scenario"] == "room" and sos["seeds"] == 3 and sos["mean"] == pytest.approx(0.4)
    assert {"iqm", "iqm_ci_low", "iqm_ci_high"} <= set(sos) and sos["iqm_ci_low"] <= sos["iqm"] <= sos["iqm_ci_high"]
    assert sos["absolute"] == pytest.approx(0.6) and sos["absolute_seeds"] == 2  # the seeds that have one
    assert rows["mappo"]["absolute"] is None
    tree = marl_eval_layout(results)
    run = tree["BoxPush"]["room"]["sos"]["run_1"]
    assert run["step_0"] == {"step_count": 500, "success_rate": [0.3]}
    assert run["step_1"] == {"step_count": 1000, "success_rate": [0.6]}
    assert run["absolute_metrics"] == {"success_rate": [0.8]}
    assert tree["BoxPush"]["room"]["sos"]["run_2"]["absolute_metrics"] == {"success_rate": [0.4]}  # the final one


def test_the_files_are_written(tmp_path: Path) -> None:
    results = [_result(s, a, k, v) for s in ("room", "maze") for a, v in (("sos", 0.5), ("qmix", 0.1)) for k in range(3)]
    written = write_marl_eval(tmp_path, results, ["sos", "qmix"])
    assert [p.name for p in written] == ["summary.json", "marl_eval.json", "performance_profile.png"]
    assert len(json.loads((tmp_path / "summary.json").read_text())) == 4
    assert (tmp_path / "performance_profile.png").stat().st_size > 1000
    assert write_marl_eval(tmp_path / "none", []) == []
