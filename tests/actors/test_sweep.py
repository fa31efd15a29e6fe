"""A sweep file's parsing and checks, each trial's run config and resources, the results table: no Ray cluster."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
import yaml

from actors.run_config import load_run_config, run_config_dict
from actors.run_dir import RunDirectory
from actors.sweep import Choice, Grid, SweepError, Uniform, check_sweep, load_sweep, parse_sweep, trial_config
from actors.sweep_results import (Row, config_rows, config_table_lines, rows_from_grid, sort_rows, table_lines,
                                  write_best_config, write_results)
from actors.sweep_trial import param_space, trial_bundles
from common.input_error import InputError
from actors.run_config import scenario_config

ROOT = Path(__file__).resolve().parents[2]
SPACE = {"learner.lr": {"loguniform": [1e-4, 1e-2]}, "loss.entropy_coef": {"uniform": [0.0, 0.05]},
         "grouping.mode": {"choice": ["single", "random"]}}


def _data(**changes: Any) -> dict[str, Any]:
    data: dict[str, Any] = {"scenario": "arena-1b2a-10", "space": dict(SPACE), "budget_steps": 20_000, "trials": 3}
    data.update(changes)
    return {k: v for k, v in data.items() if v is not None}


def _spec(tmp_path: Path, **changes: Any) -> Any:
    return parse_sweep(_data(**changes), tmp_path, scenario_config)


def test_the_example_sweep_file_parses_and_checks() -> None:
    spec = load_sweep(ROOT / "configs" / "sweeps" / "close-1b2a-10.yaml", scenario_config)
    assert spec.scenario == "close-1b2a-10" and spec.metric == "success_rate" and spec.mode == "max"
    assert spec.asha is not None and spec.asha.grace_steps < spec.budget_steps
    assert dict(spec.space)["loss.entropy_coef"] == Uniform(0.005, 0.1, log=True)
    assert spec.base["grouping"]["mode"] == "single"  # the base file, read relative to the sweep file


@pytest.mark.parametrize("path", sorted((ROOT / "configs" / "sweeps").glob("*.yaml")), ids=lambda p: p.name)
def test_every_shipped_sweep_file_checks(path: Path) -> None:
    check_sweep(load_sweep(path, scenario_config))


def test_the_leader_sweep_repeats_each_value_on_four_seeds() -> None:
    spec = load_sweep(ROOT / "configs" / "sweeps" / "close-1b2a-10-leader.yaml", scenario_config)
    assert spec.seeded and spec.asha is None and spec.total_trials == 8
    assert dict(spec.space)["seed"] == Grid((1, 2, 3, 4))


def test_a_trial_config_is_the_base_the_fixed_settings_the_sample_and_the_budget(tmp_path: Path) -> None:
    spec = _spec(tmp_path, set=["rollout.envs_per_worker=8", "limits.minutes=5"],
                 base={"rollout": {"num_workers": 1}, "limits": {"eval_every": 4}, "cluster": {"metrics_port": 9100}})
    config = trial_config(spec, {"learner.lr": 0.002, "loss.entropy_coef": 0.01, "grouping.mode": "random"},
                          "127.0.0.1:6380")
    assert (config.learner.lr, config.loss.entropy_coef, config.grouping.mode.value) == (0.002, 0.01, "random")
    assert (config.rollout.num_workers, config.rollout.envs_per_worker, config.limits.eval_every) == (1, 8, 4)
    # what the sweep sets itself: scenario, budget (no time limit), no metrics port clash between trials, cluster
    assert config.scenario == "arena-1b2a-10" and config.limits.env_steps == 20_000 and config.limits.minutes == 0
    assert config.cluster.metrics_port == 0 and config.cluster.address == "127.0.0.1:6380"


def test_without_a_base_the_scenarios_recipe_is_the_base(tmp_path: Path) -> None:
    config = check_sweep(_spec(tmp_path))
    recipe = load_run_config(ROOT / "configs" / "arena-1b2a-10.yaml")
    assert config.probe == recipe.probe and config.rollout == recipe.rollout and config.limits.eval_every == 5
    assert _spec(tmp_path, scenario="close-2b4a-30").base == {}  # no recipe shipped: the defaults


def test_a_base_file_and_a_list_choice(tmp_path: Path) -> None:
    (tmp_path / "base.yaml").write_text("rollout:\n  length: 16\n")
    spec = _spec(tmp_path, base="base.yaml", space={"model.env_cnn_channels": {"choice": [[4, 8], [8, 16]]}})
    assert spec.space == (("model.env_cnn_channels", Choice(((4, 8), (8, 16)))),)
    config = trial_config(spec, {"model.env_cnn_channels": [8, 16]})
    assert config.rollout.length == 16 and config.model.env_cnn_channels == (8, 16)


def test_the_stored_form_of_a_spec_parses_back_to_the_same_spec(tmp_path: Path) -> None:
    space = {**SPACE, "model.env_cnn_channels": {"choice": [[4, 8], [8, 16]]}}
    spec = _spec(tmp_path, asha={"grace_steps": 5000}, set=["rollout.length=16"], space=space)
    again = parse_sweep(yaml.safe_load(yaml.safe_dump(spec.as_data(), sort_keys=False)), Path("/nowhere"))
    assert again == spec


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"space": {"learner.lrr": {"uniform": [0.1, 0.2]}}}, "unknown config key 'learner.lrr'"),
        ({"space": {"rollout.bogus": {"choice": [1]}}}, "unknown config key 'rollout.bogus'"),
        ({"space": {"learner.lr": {"choice": []}}}, "choice needs a non-empty list"),
        ({"space": {"learner.lr": {"uniform": [0.2, 0.2]}}}, "uniform needs low < high"),
        ({"space": {"learner.lr": {"uniform": [0.3, 0.2]}}}, "uniform needs low < high"),
        ({"space": {"learner.lr": {"loguniform": [0.0, 0.2]}}}, "loguniform needs low > 0"),
        ({"space": {"learner.lr": {"loguniform": [-1.0, 0.2]}}}, "loguniform needs low > 0"),
        ({"space": {"learner.lr": {"normal": [0.0, 1.0]}}}, "unknown kind 'normal'"),
        ({"space": {"learner.lr": 0.1}}, "give one of choice, grid, uniform, loguniform"),
        ({"space": {"seed": {"grid": []}}}, "grid needs a non-empty list"),
        ({"space": {"seed": {"grid": [1, 2, 1]}}}, "grid lists a value twice"),
        ({"space": {"seed": {"grid": [1, 2]}}}, "asha with a seed dimension would stop a config's unlucky seeds"),
        ({"space": {}}, "space must map at least one run-config key"),
        ({"space": None}, "space must map at least one run-config key"),
        ({"space": {"learner.epochs": {"uniform": [1, 4]}}}, "an int key; give it a choice"),
        ({"space": {"learner": {"choice": [1]}}}, "a section, not a key"),
        ({"space": {"grouping.mode": {"choice": ["single", "solo"]}}}, "'solo' is not a valid GroupingMode"),
        ({"space": {"rollout.num_workers": {"choice": [1, 0]}}}, "rollout.num_workers must be >= 1"),
        ({"space": {"limits.env_steps": {"choice": [1000, 2000]}}}, "the sweep sets this key itself"),
        ({"space": {"placement.rollout": {"choice": ["", "rollout"]}}}, "leave the placement to Ray in a sweep"),
        ({"set": ["placement.learner=head"]}, "leave the placement to Ray in a sweep"),
        ({"metric": "succes_rate"}, "metric 'succes_rate' is not a number of an evaluation"),
        ({"mode": "best"}, "mode must be max or min"),
        ({"budget_steps": None}, "budget_steps must be an integer >= 1"),
        ({"budget_steps": 0}, "budget_steps must be an integer >= 1"),
        ({"budget_steps": "lots"}, "budget_steps must be an integer >= 1"),
        ({"budget_steps": 2000}, "ends before a trial's first periodic evaluation"),
        ({"budget_steps": 500, "asha": False}, "less than one update"),
        ({"asha": {"grace_steps": 20_000}}, "must be below budget_steps"),
        ({"asha": {"reduction_factor": 1}}, "reduction_factor must be a number > 1"),
        ({"asha": {"grace": 10}}, "unknown asha key 'grace'"),
        ({"trials": 0}, "trials must be an integer >= 1"),
        ({"scenario": None}, "the sweep needs a scenario"),
        ({"scenario": "close-2b4a-31"}, "unknown scenario"),
        ({"base": {"rollout": {"lenght": 4}}}, "unknown config key 'rollout.lenght'"),
        ({"base": "missing.yaml"}, "cannot read the base run config"),
        ({"set": "rollout.length=4"}, "set must be a list of KEY=VALUE strings"),
        ({"spaces": {}}, "unknown sweep key 'spaces'"),
    ],
)
def test_a_bad_sweep_is_one_error_naming_what_is_wrong(tmp_path: Path, changes: dict[str, Any], message: str) -> None:
    data = _data(**changes)
    for key, value in changes.items():
        if value is None:
            data.pop(key, None)
    with pytest.raises(InputError) as err:  # SweepError, ConfigError, BoxPushError: all one line, exit 2
        check_sweep(parse_sweep(data, tmp_path, scenario_config))
    assert message in str(err.value) and "\n" not in str(err.value)


def test_a_base_without_periodic_evaluations_cannot_be_stopped_by_asha(tmp_path: Path) -> None:
    with pytest.raises(SweepError, match="limits.eval_every is 0"):
        check_sweep(_spec(tmp_path, set=["limits.eval_every=0"]))
    check_sweep(_spec(tmp_path, set=["limits.eval_every=0"], asha=False))  # without ASHA it may evaluate at the end


def test_a_trial_asks_for_its_services_resources_and_none_for_itself(tmp_path: Path) -> None:
    config = trial_config(_spec(tmp_path), {"learner.lr": 1e-3})
    assert trial_bundles(config) == [{}, {"CPU": 1.0}]  # the recipe: learner 0.5 + one rollout worker 0.5
    bigger = load_run_config(None, ["rollout.num_workers=3", "probe.num_workers=2", "cluster.learner_num_gpus=1"])
    assert trial_bundles(bigger) == [{}, {"CPU": 0.5 + 3 * 0.5 + 2 * 0.25, "GPU": 1.0}]


def test_the_search_space_goes_to_tune_as_its_samplers(tmp_path: Path) -> None:
    from ray.tune.search.sample import Categorical, Float

    space = param_space(_spec(tmp_path, space={**SPACE, "model.env_cnn_channels": {"choice": [[4, 8]]}}))
    assert isinstance(space["learner.lr"], Float) and isinstance(space["loss.entropy_coef"], Float)
    assert (space["learner.lr"].lower, space["learner.lr"].upper) == (1e-4, 1e-2)
    assert isinstance(space["grouping.mode"], Categorical) and space["grouping.mode"].categories == ["single", "random"]
    assert space["model.env_cnn_channels"].categories == [[4, 8]]
    samples = [space["learner.lr"].sample() for _ in range(200)]
    assert all(1e-4 <= s <= 1e-2 for s in samples) and sum(s < 1e-3 for s in samples) > 60  # log-uniform: half below


def test_a_grid_runs_every_sample_at_every_value_and_a_seed_grid_makes_a_seeded_sweep(tmp_path: Path) -> None:
    space = {"loss.entropy_coef": {"uniform": [0.0, 0.05]}, "learner.epochs": {"grid": [1, 2]},
             "seed": {"grid": [1, 2, 3]}}
    spec = _spec(tmp_path, space=space, trials=2, asha=False)
    check_sweep(spec)
    assert dict(spec.space)["seed"] == Grid((1, 2, 3)) and spec.seeded and spec.total_trials == 2 * 2 * 3
    assert not _spec(tmp_path).seeded and _spec(tmp_path).total_trials == 3
    again = parse_sweep(yaml.safe_load(yaml.safe_dump(spec.as_data(), sort_keys=False)), Path("/nowhere"))
    assert again == spec
    assert trial_config(spec, {"seed": 2, "learner.epochs": 1}).seed == 2
    tune_space = param_space(spec)
    assert tune_space["seed"] == {"grid_search": [1, 2, 3]} and tune_space["learner.epochs"] == {"grid_search": [1, 2]}


def _seeded_row(trial: str, lr: float, seed: int, final: float | None, run_dir: str = "") -> Row:
    return Row(trial, "finished" if final is not None else "error", 20_000, final, final,
               {"learner.lr": lr, "seed": seed}, {} if final is None else {"success_rate": final}, run_dir)


def test_a_seeded_sweep_ranks_configs_by_their_mean_over_the_seeds(tmp_path: Path) -> None:
    spec = _spec(tmp_path, space={"learner.lr": {"choice": [1e-3, 2e-3]}, "seed": {"grid": [1, 2, 3]}}, asha=False)
    run_dir = RunDirectory(tmp_path / "runs" / "b2")
    run_dir.create(trial_config(spec, {"learner.lr": 2e-3, "seed": 2}))
    # lr 1e-3 has the single best trial (0.9) but the worse mean; lr 2e-3 one failed seed, the better mean
    rows = sort_rows([_seeded_row("a1", 1e-3, 1, 0.9), _seeded_row("a2", 1e-3, 2, 0.1), _seeded_row("a3", 1e-3, 3, 0.2),
                      _seeded_row("b1", 2e-3, 1, 0.5), _seeded_row("b2", 2e-3, 2, 0.7, str(run_dir.root)),
                      _seeded_row("b3", 2e-3, 3, None)], "max")
    configs = config_rows(rows, spec)
    assert [c.params for c in configs] == [{"learner.lr": 2e-3}, {"learner.lr": 1e-3}]
    assert configs[0].mean == pytest.approx(0.6) and configs[0].finals == {1: 0.5, 2: 0.7, 3: None}
    assert configs[1].mean == pytest.approx(0.4) and len(configs[1].reported) == 3
    lines = config_table_lines(configs, spec)
    assert lines[0].split()[:5] == ["rank", "mean_success_rate", "min", "max", "seeds"]
    assert lines[1].split()[:6] == ["1", "0.6", "0.5", "0.7", "2/3", "0.002"]
    paths = write_results(tmp_path, rows, spec)
    assert tmp_path / "by_config.csv" in paths
    table = list(csv.DictReader((tmp_path / "by_config.csv").open()))
    assert [(r["rank"], r["seeds_reported"]) for r in table] == [("1", "2"), ("2", "3")]
    assert [float(r["mean_success_rate"]) for r in table] == pytest.approx([0.6, 0.4])
    assert json.loads((tmp_path / "results.json").read_text())["configs"][0]["finals"] == {"1": 0.5, "2": 0.7,
                                                                                           "3": None}
    best = write_best_config(tmp_path, rows, spec)  # the best mean's config (at its best seed), not the best trial
    assert best is not None and load_run_config(best).learner.lr == 2e-3 and load_run_config(best).seed == 2


def _row(trial: str, final: float | None, best: float | None, steps: int = 20_000, status: str = "finished",
         run_dir: str = "") -> Row:
    return Row(trial, status, steps, final, best, {"learner.lr": 1e-3}, {} if final is None else {"success_rate": final},
               run_dir)


def test_rows_sort_by_the_final_metric_then_the_best_then_env_steps() -> None:
    rows = [_row("a", 0.5, 0.5), _row("b", 0.9, 0.9), _row("c", None, None, status="error"), _row("d", 0.5, 0.8),
            _row("e", 0.5, 0.8, steps=10_000, status="stopped")]
    assert [r.trial for r in sort_rows(rows, "max")] == ["b", "d", "e", "a", "c"]
    assert [r.trial for r in sort_rows(rows, "min")] == ["a", "d", "e", "b", "c"]


def test_the_results_are_a_table_csv_json_and_the_best_config_train_takes(tmp_path: Path) -> None:
    spec = _spec(tmp_path)
    run_dir = RunDirectory(tmp_path / "runs" / "t1")
    trial = trial_config(spec, {"learner.lr": 0.002}, "auto")
    run_dir.create(trial)
    rows = sort_rows([_row("t0", 0.25, 0.5, run_dir="/elsewhere"), _row("t1", 0.75, 0.75, run_dir=str(run_dir.root))],
                     "max")
    lines = table_lines(rows, spec)
    assert lines[0].split()[:6] == ["rank", "trial", "status", "env_steps", "success_rate", "best_success_rate"]
    assert lines[1].split()[:2] == ["1", "t1"] and lines[2].split()[:2] == ["2", "t0"]
    write_results(tmp_path, rows, spec)
    with (tmp_path / "results.csv").open() as handle:
        header = next(csv.reader(handle))
    assert header == ["rank", "trial", "status", "env_steps", "success_rate", "best_success_rate", "reach_rate",
                      "mean_return", "mean_length", "learner.lr", "loss.entropy_coef", "grouping.mode", "run_dir",
                      "error"]
    table = list(csv.DictReader((tmp_path / "results.csv").open()))
    assert [(r["trial"], float(r["success_rate"])) for r in table] == [("t1", 0.75), ("t0", 0.25)]
    assert json.loads((tmp_path / "results.json").read_text())["trials"][0]["trial"] == "t1"
    best = write_best_config(tmp_path, rows, spec)
    assert best is not None
    loaded = load_run_config(best)  # what `sosmarl train --config` does with it
    assert loaded.learner.lr == 0.002 and loaded.cluster.address == ""  # a train run picks its own cluster
    assert run_config_dict(loaded) == {**run_config_dict(trial), "cluster": {**run_config_dict(trial)["cluster"],
                                                                             "address": ""}}
    assert write_best_config(tmp_path, [_row("x", None, None, status="error")], spec) is None


def test_rows_from_tunes_results_tell_finished_stopped_unevaluated_and_failed_trials(tmp_path: Path) -> None:
    import pandas as pd

    spec = _spec(tmp_path)

    def result(trial: str, reports: list[tuple[int, float]], error: Exception | None = None) -> SimpleNamespace:
        history = pd.DataFrame([{"env_steps": s, "success_rate": v} for s, v in reports]) if reports else None
        last: dict[str, Any] = {"trial_id": trial}  # what Tune holds for a trial before its first report
        if reports:
            last |= {"env_steps": reports[-1][0], "success_rate": reports[-1][1], "reach_rate": 1.0,
                     "run_dir": f"/runs/{trial}"}
        return SimpleNamespace(metrics=last, metrics_dataframe=history, config={"learner.lr": 0.001}, error=error,
                               path=f"/tune/sweep_trial_{trial}_0_lr=0.001")

    grid = [result("a", [(5000, 0.5), (10_000, 0.25)]), result("b", [(5000, 0.4), (20_000, 0.75)]),
            result("c", []), result("d", [(5000, 0.0)], RuntimeError("the learner died"))]
    rows = rows_from_grid(grid, spec)
    assert [(r.trial, r.status, r.env_steps, r.final, r.best) for r in rows] == [
        ("b", "finished", 20_000, 0.75, 0.75), ("a", "stopped", 10_000, 0.25, 0.5), ("d", "error", 5000, 0.0, 0.0),
        ("c", "unevaluated", 0, None, None)]
    assert rows[0].metrics == {"success_rate": 0.75, "reach_rate": 1.0} and rows[0].run_dir == "/runs/b"
    assert rows[0].params == {"learner.lr": 0.001, "loss.entropy_coef": None, "grouping.mode": None}
    assert "the learner died" in rows[2].error
