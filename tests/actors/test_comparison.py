"""``sosmarl compare``: the plan, skipping finished cells, the tables and plots from stored results, one real cell."""

from __future__ import annotations

import csv
import io
import json
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from actors.comparison import Budget, Cell, expand_algos, plan, result_path, run_comparison, train_cell
from actors.comparison_tables import mean_ci, seed_band, write_curves, write_tables
from actors.run_config import load_run_config
from tests.actors.tiny_run import TINY


def _record(cell: Cell, success: float, reach: float, steps: float | None) -> dict[str, Any]:
    return {"scenario": cell.scenario, "algo": cell.algo, "seed": cell.seed,
            "eval": {"success_rate": success, "reach_rate": reach, "mean_steps_to_finish": steps},
            "curve": [(0, 0.0, 0.0, 0.0), (100, success / 2, reach / 2, 1.0), (200 + cell.seed, success, reach, 2.0)]}


def test_plan_expands_the_sos_ablations() -> None:
    assert expand_algos(["sos", "mappo", "qmix"]) == ["sos", "sos-single", "sos-random", "sos-none", "mappo", "qmix"]
    assert expand_algos(["mappo", "sos"], ablations=False) == ["mappo", "sos"]
    with pytest.raises(ValueError, match="unknown algorithm 'dqn'"):
        expand_algos(["dqn"])
    cells = plan(["a", "b"], ["sos", "qmix"], 3)
    assert len(cells) == 12 and cells[0] == Cell("a", "sos", 0) and cells[-1] == Cell("b", "qmix", 2)


def test_each_cell_gets_its_algorithm_whatever_the_scenario_recipe_chose() -> None:
    # configs/close-1b2a-10.yaml trains SOS with single grouping and no probe pool; its `sos` cell must still be
    # the paper's learned grouping with the probe pool, not a copy of `sos-single`.
    from actors.comparison import cell_overrides
    from actors.run_config import load_run_config, scenario_config

    recipe = scenario_config("close-1b2a-10")
    assert recipe is not None
    budget = Budget(env_steps=1000)
    expected = {"sos": ("auto", 1), "sos-single": ("single", 0), "sos-random": ("random", 0),
                "sos-none": ("none", 0), "mappo": ("none", 0), "qmix": ("none", 0)}
    for algo, (mode, probes) in expected.items():
        config = load_run_config(recipe, cell_overrides(Cell("close-1b2a-10", algo, 2), budget))
        assert (config.grouping.mode.value, config.probe.num_workers) == (mode, probes), algo
        assert config.algorithm.value == algo.split("-")[0] and config.seed == 2
        assert config.limits.env_steps == 1000
    # A user's --set still comes last and wins.
    config = load_run_config(recipe, cell_overrides(Cell("close-1b2a-10", "sos", 0), budget, ["probe.num_workers=2"]))
    assert config.probe.num_workers == 2


def test_finished_cells_are_skipped_and_progress_shows_an_eta(tmp_path: Path) -> None:
    cells = plan(["s"], ["mappo", "qmix"], 2)
    trained: list[Cell] = []

    def fake_train(cell: Cell, out: Path, budget: Budget, settings: Any, report: Any, stop: Any) -> dict[str, Any]:
        trained.append(cell)
        report(type("P", (), {"env_steps": 10, "success_rate": 0.5})())
        return _record(cell, 0.5, 0.75, 30.0)

    (tmp_path / "cells").mkdir()
    result_path(tmp_path, cells[1]).write_text(json.dumps(_record(cells[1], 1.0, 1.0, 20.0)))
    stream = io.StringIO()
    assert run_comparison(cells, tmp_path, Budget(minutes=0.01), train=fake_train, stream=stream) == (3, 1)
    assert cells[1] not in trained and len(trained) == 3
    text = stream.getvalue()
    assert "1 of 4 cells already have results" in text and "[cell 2/4] s mappo seed 1" not in text
    assert "[cell 4/4] s qmix seed 1" in text and "ETA" in text
    trained.clear()
    assert run_comparison(cells, tmp_path, Budget(minutes=0.01), train=fake_train, stream=io.StringIO()) == (0, 4)
    assert not trained


def test_tables_and_curves_from_stored_results(tmp_path: Path) -> None:
    (tmp_path / "cells").mkdir()
    successes = {"mappo": [1.0, 0.5, 0.0], "sos": [1.0, 1.0, 1.0]}
    for algo, values in successes.items():
        for seed, s in enumerate(values):
            cell = Cell("close-2b4a-30", algo, seed)
            steps = None if s == 0.0 else 40.0 + seed
            result_path(tmp_path, cell).write_text(json.dumps(_record(cell, s, (1 + s) / 2, steps)))
    written = {p.name for p in write_tables(tmp_path)}
    assert {"table_success.md", "table_success.csv", "table_reach.md", "table_steps.csv"} <= written
    md = (tmp_path / "table_success.md").read_text()
    assert md.index("SoS-MARL") < md.index("MAPPO")  # the paper's row order
    mean, lo, hi, n = mean_ci([1.0, 0.5, 0.0])
    assert n == 3 and mean == 0.5 and hi - mean == pytest.approx(4.303 * 0.5 / 3**0.5)
    assert "| algorithm | close-2b4a-30 |\n" in md  # one column per scenario
    assert "| MAPPO | 50% [0%, 100%] |\n" in md and "| SoS-MARL (auto) | 100% [100%, 100%] |\n" in md
    rows = {(r["algorithm"], r["metric"]): r for r in csv.DictReader((tmp_path / "table_steps.csv").open())}
    assert rows[("mappo", "mean_steps_to_finish")]["seeds"] == "2"  # the seed that never finished has no steps
    assert float(rows[("sos", "mean_steps_to_finish")]["mean"]) == pytest.approx(41.0)
    (png,) = write_curves(tmp_path)
    assert png.name == "curves_close-2b4a-30.png" and png.stat().st_size > 1000
    import matplotlib.image

    assert matplotlib.image.imread(png).shape[1] == 600  # no periodic evaluations: the training panel alone
    for path in (tmp_path / "cells").glob("*.json"):  # cells that evaluated along the way get a second panel
        record = json.loads(path.read_text())
        record["evals"] = [{"env_steps": 0, "success_rate": 0.0}, {"env_steps": 200, "success_rate": 0.5}]
        path.write_text(json.dumps(record))
    (png,) = write_curves(tmp_path)
    assert matplotlib.image.imread(png).shape[1] == 1100


def _band_reference(curves: list[np.ndarray], points: int) -> tuple[list[float], list[float], list[float],
                                                                   list[float]]:
    # One grid point and one seed at a time, with linear interpolation written out.
    end = min(c[-1][0] for c in curves)
    grid = [end * k / (points - 1) for k in range(points)]
    means, lows, highs = [], [], []
    for x in grid:
        ys = []
        for c in curves:
            j = max(i for i in range(len(c)) if c[i][0] <= x)
            if j == len(c) - 1:
                ys.append(c[j][1])
            else:
                (x0, y0), (x1, y1) = c[j], c[j + 1]
                ys.append(y0 + (y1 - y0) * (x - x0) / (x1 - x0))
        means.append(sum(ys) / len(ys))
        lows.append(min(ys))
        highs.append(max(ys))
    return grid, means, lows, highs


def test_seed_band_matches_a_loop_reference() -> None:
    rng = np.random.default_rng(0)
    curves = []
    for length in (5, 9, 3):
        xs = np.concatenate([[0.0], np.sort(rng.uniform(1, 1000, length - 1))])
        curves.append(np.stack([xs, rng.uniform(0, 1, length)], 1))
    band = seed_band(curves, points=17)
    assert band is not None
    for got, want in zip(band, _band_reference(curves, 17)):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    assert seed_band([np.zeros((1, 2))]) is None and seed_band([np.zeros((0, 2))]) is None


def test_one_real_cell_then_skipped(ray_cluster: object, tmp_path: Path) -> None:
    cells = [Cell("close-1b2a-10", "mappo", 0)]
    settings = [s for s in TINY if not s.startswith("scenario=")] + [
        "rollout.num_workers=1", "baselines.mappo.ppo_epochs=1", "limits.eval_every=0"]
    budget = Budget(env_steps=64, minutes=2.0)  # two updates, whatever the machine's load; the minutes a ceiling
    assert run_comparison(cells, tmp_path, budget, settings, train=train_cell, stream=io.StringIO()) == (1, 0)
    record = json.loads(result_path(tmp_path, cells[0]).read_text())
    assert record["algo"] == "mappo" and record["updates"] >= 2 and len(record["curve"]) >= 2
    assert 0.0 <= record["eval"]["success_rate"] <= 1.0 and "success_ci95" in record["eval"]
    # the absolute metric: the run's best policy (here its final evaluation's) with 10x the episodes
    episodes = load_run_config(None, settings).limits.eval_episodes
    assert record["absolute"]["episodes"] == 10 * episodes and record["absolute"]["best"]["policy_version"] >= 2
    assert run_comparison(cells, tmp_path, budget, settings, train=train_cell, stop=threading.Event(),
                          stream=io.StringIO()) == (0, 1)
    assert write_tables(tmp_path)


@pytest.mark.slow  # starts a process (the fast lane starts none)
def test_compare_cli_tables_only_and_latency(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sosmarl.cli import main
    from sosmarl.commands.compare_cmd import write_latency

    assert main(["compare", "--tables-only", "--out", str(tmp_path)]) == 0
    assert "no cell results" in capsys.readouterr().err
    (tmp_path / "cells").mkdir()
    cell = Cell("arena-4b8a-35", "qmix", 0)
    result_path(tmp_path, cell).write_text(json.dumps(_record(cell, 1.0, 1.0, 55.0)))
    record = _record(Cell("arena-4b8a-35", "mappo", 0), 0.5, 0.75, 60.0)
    record["episodes"] = {"length": [50, 300, 70, 40], "success": [True, False, True, True]}
    result_path(tmp_path, Cell("arena-4b8a-35", "mappo", 0)).write_text(json.dumps(record))
    record["seed"], record["episodes"] = 1, {"length": [60, 90, 300, 40], "success": [True, True, False, True]}
    result_path(tmp_path, Cell("arena-4b8a-35", "mappo", 1)).write_text(json.dumps(record))
    assert main(["compare", "--tables-only", "--out", str(tmp_path)]) == 0
    assert "| QMIX | 55.0 |" in (tmp_path / "table_steps.md").read_text()
    fixed = (tmp_path / "table_fixed_starts_arena-4b8a-35.md").read_text()
    assert "| algorithm | run-1 | run-2 | run-3 | run-4 | AVG |" in fixed
    assert "| MAPPO | 55.0 | 90.0 (1/2) | 70.0 (1/2) | 40.0 | 58.3 |" in fixed
    assert "| QMIX |" not in fixed  # a result without per-start episodes has no row
    rows = json.loads((tmp_path / "summary.json").read_text())  # the MARL evaluation protocol's files too
    assert {(r["algorithm"], r["seeds"]) for r in rows} == {("mappo", 2), ("qmix", 1)}
    assert set(json.loads((tmp_path / "marl_eval.json").read_text())["BoxPush"]["arena-4b8a-35"]) == {"mappo", "qmix"}
    assert main(["compare", "--scenarios", "close-1b2a-10", "--budget-minutes", "0"]) == 2
    assert "a budget needs --budget-steps > 0 or --budget-minutes > 0" in capsys.readouterr().err
    assert main(["compare", "--scenarios", "close-1b2a-10", "--budget-steps", "100", "--parallel", "0"]) == 2
    assert "--parallel must be >= 1, got 0" in capsys.readouterr().err
    table = write_latency(tmp_path, rounds=1).read_text()
    for row in ("Single-group", "No-group", "Auto-group"):
        assert f"| {row} |" in table
    assert "100 agents" in table and "[89.6]" in table


def test_budget_is_validated_and_measures_the_nearer_limit() -> None:
    for bad in ({}, {"env_steps": -1, "minutes": 1.0}, {"minutes": -1.0}):
        with pytest.raises(ValueError, match="a budget needs"):
            Budget(**bad)
    both = Budget(env_steps=1000, minutes=10.0)
    assert both.fraction_done(250, 60.0) == pytest.approx(0.25)  # steps nearer than minutes (0.1)
    assert both.fraction_done(100, 300.0) == pytest.approx(0.5)  # minutes nearer
    assert Budget(env_steps=1000).fraction_done(5000, 1e9) == 1.0
    assert both.describe() == "1,000 env steps or 10 min"


def test_parallel_cells_train_at_once_and_a_failure_stops_the_rest(tmp_path: Path) -> None:
    cells = plan(["s"], ["mappo"], 4)
    together = threading.Barrier(2, timeout=10)  # only passes if two cells are in train() at the same time

    def paired_train(cell: Cell, out: Path, budget: Budget, settings: Any, report: Any, stop: Any) -> dict[str, Any]:
        together.wait()
        return _record(cell, 0.5, 0.5, 10.0)

    stream = io.StringIO()
    assert run_comparison(cells, tmp_path, Budget(env_steps=10), train=paired_train, stream=stream, parallel=2) == (4, 0)
    assert all(result_path(tmp_path, c).is_file() for c in cells)

    stopped: list[Cell] = []

    def failing_train(cell: Cell, out: Path, budget: Budget, settings: Any, report: Any, stop: Any) -> dict[str, Any]:
        if cell.seed == 0:
            raise RuntimeError("cell 0 broke")
        assert stop.wait(10), "the failure did not stop the cell beside it"
        stopped.append(cell)
        return {}

    other = tmp_path / "other"
    with pytest.raises(RuntimeError, match="cell 0 broke"):
        run_comparison(cells, other, Budget(env_steps=10), train=failing_train, stream=io.StringIO(), parallel=2)
    assert stopped == [cells[1]]  # the cell beside it was stopped; the queued ones never started
    assert not (other / "cells").exists() or not any((other / "cells").iterdir())


def test_two_real_cells_in_processes_of_their_own_on_a_joined_cluster(ray_cluster: Any, tmp_path: Path) -> None:
    from sosmarl.commands.compare_cell import train_cell_in_process_of_its_own

    cells = [Cell("close-1b2a-10", "mappo", 0), Cell("close-1b2a-10", "qmix", 0)]
    # both children join the session's cluster, which listens on loopback only (the context names the host's IP)
    address = "127.0.0.1:" + ray_cluster.get_runtime_context().gcs_address.rsplit(":", 1)[1]
    settings = [s for s in TINY if not s.startswith("scenario=")] + [
        "rollout.num_workers=1", "baselines.mappo.ppo_epochs=1", "limits.eval_every=0", f"cluster.address={address}",
        "rollout.num_cpus=0.25", "cluster.learner_num_cpus=0.25"]  # both runs fit beside other tests' actors
    stream = io.StringIO()
    assert run_comparison(cells, tmp_path, Budget(env_steps=64, minutes=3.0), settings,
                          train=train_cell_in_process_of_its_own, stream=stream, parallel=2) == (2, 0)
    for cell in cells:
        record = json.loads(result_path(tmp_path, cell).read_text())
        assert record["algo"] == cell.algo and record["updates"] >= 2 and record["budget"]["env_steps"] == 64
        assert (tmp_path / "logs" / f"{cell.key}.log").is_file()
    assert "steps " in stream.getvalue()  # progress lines came back from the children
