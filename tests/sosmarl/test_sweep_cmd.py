"""``sosmarl sweep``: bad input is one line before Ray starts; a tiny real sweep on Ray Tune end to end."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import yaml

from sosmarl.cli import main
from tests.tiny import TINY_MODEL_SETS

ROOT = Path(__file__).resolve().parents[2]
TINY = [  # tests/actors/test_service.py's tiny model, a few updates between evaluations
    *TINY_MODEL_SETS,
    "rollout.envs_per_worker=4", "rollout.length=8", "learner.epochs=1", "learner.minibatches=1",
    "limits.checkpoint_every=8", "limits.eval_every=8", "limits.eval_episodes=2",
]


def _sweep_file(folder: Path, **changes: Any) -> Path:
    data: dict[str, Any] = {
        "scenario": "arena-1b2a-10", "set": TINY, "trials": 2, "budget_steps": 1024, "seed": 3,
        "space": {"learner.lr": {"loguniform": [1e-4, 3e-3]}, "loss.entropy_coef": {"uniform": [0.0, 0.05]}},
        "asha": {"grace_steps": 256, "reduction_factor": 2},
    }
    data.update(changes)
    path = folder / "sweep.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _one_line_error(capsys: pytest.CaptureFixture[str], needle: str) -> None:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and needle in err[0], err


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"space": {"learner.bogus": {"uniform": [0.1, 0.2]}}}, "unknown config key 'learner.bogus'"),
        ({"space": {"learner.lr": {"choice": []}}}, "choice needs a non-empty list"),
        ({"space": {"learner.lr": {"uniform": [0.5, 0.1]}}}, "uniform needs low < high"),
        ({"space": {"learner.lr": {"loguniform": [0, 0.1]}}}, "loguniform needs low > 0"),
        ({"metric": "win_rate"}, "metric 'win_rate' is not a number of an evaluation"),
        ({"budget_steps": -5}, "budget_steps must be an integer >= 1"),
        ({"budget_steps": 250, "asha": {"grace_steps": 100}}, "ends before a trial's first periodic evaluation"),
    ],
)
def test_a_bad_sweep_is_one_line_and_exit_2_before_anything_starts(
    changes: dict[str, Any], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    assert main(["sweep", "--config", str(_sweep_file(tmp_path, **changes)), "--out", str(out)]) == 2
    _one_line_error(capsys, message)
    assert not out.exists()  # nothing written, no Ray started


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--parallel", "0"], "--parallel must be >= 1"),
        (["--set-nothing"], ""),
    ],
)
def test_bad_flags_are_refused(extra: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["sweep", "--config", str(_sweep_file(tmp_path)), "--out", str(tmp_path / "out"), *extra]
    if not message:  # argparse's own usage error, also exit 2
        with pytest.raises(SystemExit) as exit_:
            main(argv)
        assert exit_.value.code == 2
        return
    assert main(argv) == 2
    _one_line_error(capsys, message)


def test_resume_and_out_are_checked(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sweep = _sweep_file(tmp_path)
    assert main(["sweep", "--out", str(tmp_path / "none"), "--resume"]) == 2
    _one_line_error(capsys, "holds no sweep")
    assert main(["sweep", "--out", str(tmp_path / "none")]) == 2
    _one_line_error(capsys, "--config SWEEP.yaml is required")
    (tmp_path / "file").write_text("")
    assert main(["sweep", "--config", str(sweep), "--out", str(tmp_path / "file")]) == 2
    _one_line_error(capsys, "is a file")
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "sweep.yaml").write_text(yaml.safe_dump({"scenario": "x"}))
    assert main(["sweep", "--config", str(sweep), "--out", str(taken)]) == 2
    _one_line_error(capsys, "already holds a sweep; continue it with --resume")


def test_a_local_trial_that_cannot_fit_the_machine_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sweep = _sweep_file(tmp_path, set=[*TINY, "rollout.num_workers=8", "cluster.num_cpus=2"])
    assert main(["sweep", "--config", str(sweep), "--out", str(tmp_path / "out")]) == 2
    _one_line_error(capsys, "one trial's service asks for 4.5 CPUs")


def _sweep(*argv: str, timeout: float = 400) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "sosmarl", "sweep", *argv], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


def _trained(out: Path) -> dict[str, tuple[int, float]]:
    """Each trial's metrics.jsonl: (lines, mtime) -- what new training would change."""
    return {p.parent.name: (len(p.read_text().splitlines()), p.stat().st_mtime) for p in out.glob("runs/*/metrics.jsonl")}


@pytest.mark.slow
@pytest.mark.ray
@pytest.mark.timeout(600)
def test_a_tiny_sweep_end_to_end_writes_the_table_and_a_best_config_and_resumes_without_training(
    tmp_path: Path,
) -> None:
    from actors.run_config import load_run_config
    from actors.run_dir import RunDirectory

    out = tmp_path / "out"
    start = time.monotonic()
    done = _sweep("--config", str(_sweep_file(tmp_path)), "--out", str(out), "--parallel", "2")
    took = time.monotonic() - start
    assert done.returncode == 0, done.stderr[-3000:]
    # the table on stdout, best first, one row per trial
    lines = done.stdout.strip().splitlines()
    header = next(i for i, line in enumerate(lines) if line.startswith("rank"))
    rows = [line.split() for line in lines[header + 1:]]
    assert lines[header].split()[:6] == ["rank", "trial", "status", "env_steps", "success_rate", "best_success_rate"]
    assert [r[0] for r in rows] == ["1", "2"]
    table = list(csv.DictReader((out / "results.csv").open()))
    assert [r["trial"] for r in table] == [r[1] for r in rows]
    finals = [float(r["success_rate"]) for r in table]
    assert finals == sorted(finals, reverse=True)
    for row in table:  # each trial trained its own run through the service, with its sampled values
        run = RunDirectory(Path(row["run_dir"]))
        config = run.load_config()
        assert 1e-4 <= config.learner.lr <= 3e-3 and json.loads(row["learner.lr"]) == pytest.approx(config.learner.lr)
        assert config.limits.env_steps == 1024 and config.model.embed_dim == 16
        evals = run.read_jsonl("eval.jsonl")
        assert evals and (run.policy_path.is_file())  # ended cleanly: final policy and evaluation written
        if row["status"] == "finished":
            assert int(row["env_steps"]) >= 1024 and evals[-1]["env_steps"] >= 1024
        else:  # stopped by ASHA at a rung, with the final checkpoint a stopped run writes
            assert row["status"] == "stopped" and int(row["env_steps"]) < 1024
    data = json.loads((out / "results.json").read_text())
    assert data["metric"] == "success_rate" and [t["trial"] for t in data["trials"]] == [r["trial"] for r in table]
    # the best config is the best trial's run config, and sosmarl train's loader takes it
    best = load_run_config(out / "best_config.yaml")
    best_run = RunDirectory(Path(table[0]["run_dir"])).load_config()
    assert best == best_run
    assert took < 240, f"the tiny sweep took {took:.0f} s"
    # sosmarl train takes the best config (beside the resume below, which trains nothing)
    trained = tmp_path / "best-run"
    train = subprocess.Popen([sys.executable, "-m", "sosmarl", "train", "--config", str(out / "best_config.yaml"),
                              "--steps", "32", "--run-dir", str(trained)], cwd=ROOT, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True)
    # --resume of a finished sweep: the same table, no trial trains again
    before = _trained(out)
    again = _sweep("--out", str(out), "--resume")
    assert again.returncode == 0, again.stderr[-3000:]
    assert _trained(out) == before
    assert [line.split()[:2] for line in again.stdout.strip().splitlines()[-2:]] == [r[:2] for r in rows]
    _, train_err = train.communicate(timeout=300)
    assert train.returncode == 0, train_err[-3000:]
    assert RunDirectory(trained).load_config() == load_run_config(out / "best_config.yaml", ["limits.env_steps=32"])
    assert RunDirectory(trained).policy_path.is_file()


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_trial_that_tune_stops_ends_its_service_with_a_final_checkpoint(ray_cluster: Any, tmp_path: Path) -> None:
    # Tune's stop of a trial (ASHA's STOP decision, a stop criterion, an interrupted sweep) goes through the
    # trainable's cleanup: the run must end as a stopped train run ends, and leave no actor behind.
    from ray import tune

    from actors.run_dir import RunDirectory
    from actors.sweep import check_sweep, load_sweep
    from actors.sweep_trial import TrialPlan, param_space, trainable

    spec = load_sweep(_sweep_file(tmp_path, budget_steps=100_000, trials=1))
    config = check_sweep(spec)
    tuner = tune.Tuner(
        trainable(TrialPlan(spec, tmp_path / "runs"), config), param_space=param_space(spec),
        tune_config=tune.TuneConfig(metric="success_rate", mode="max", num_samples=1),
        run_config=tune.RunConfig(name="stop", storage_path=str(tmp_path / "tune"), verbose=0,
                                  stop={"training_iteration": 1}),
    )
    result = tuner.fit()[0]
    assert result.error is None
    run = RunDirectory(Path(result.metrics["run_dir"]))
    evals, metrics = run.read_jsonl("eval.jsonl"), run.read_jsonl("metrics.jsonl")
    assert metrics[-1]["env_steps"] < 100_000  # stopped long before its budget
    assert len(evals) >= 2, f"no final evaluation after the stop: {evals}"  # the reported one(s), then the final
    assert result.metrics["env_steps"] in [e["env_steps"] for e in evals[:-1]]
    assert evals[-1]["env_steps"] == metrics[-1]["env_steps"]
    assert run.policy_path.is_file() and (run.checkpoints / f"ckpt_{metrics[-1]['updates']:09d}.pt").is_file()
    trial = run.root.name
    deadline = time.monotonic() + 30
    while True:
        left = [a["name"] for a in ray_cluster.util.list_named_actors(all_namespaces=True) if a["name"].startswith(trial)]
        if not left or time.monotonic() > deadline:
            break
        time.sleep(0.5)
    assert not left, f"actors of the stopped trial still alive: {left}"


@pytest.mark.slow
@pytest.mark.ray
@pytest.mark.timeout(600)
def test_a_seed_grid_trains_every_config_on_every_seed_and_ranks_the_configs_by_their_mean(tmp_path: Path) -> None:
    from actors.run_config import load_run_config
    from actors.run_dir import RunDirectory

    out = tmp_path / "out"
    sweep = _sweep_file(tmp_path, trials=1, asha=None,
                        space={"loss.entropy_coef": {"grid": [0.0, 0.05]}, "seed": {"grid": [1, 2]}})
    done = _sweep("--config", str(sweep), "--out", str(out), "--parallel", "2")
    assert done.returncode == 0, done.stderr[-3000:]
    assert "sweep: 4 trials" in done.stderr
    table = list(csv.DictReader((out / "results.csv").open()))
    trained = sorted((RunDirectory(Path(r["run_dir"])).load_config().loss.entropy_coef,
                      RunDirectory(Path(r["run_dir"])).load_config().seed) for r in table)
    assert trained == [(0.0, 1), (0.0, 2), (0.05, 1), (0.05, 2)]  # every grid point once, with its own seed
    by_config = list(csv.DictReader((out / "by_config.csv").open()))
    assert sorted(json.loads(r["loss.entropy_coef"]) for r in by_config) == [0.0, 0.05]
    finals = {(json.loads(r["loss.entropy_coef"]), json.loads(r["seed"])): float(r["success_rate"]) for r in table}
    for row in by_config:
        coef = json.loads(row["loss.entropy_coef"])
        assert float(row["mean_success_rate"]) == pytest.approx((finals[(coef, 1)] + finals[(coef, 2)]) / 2)
    means = [float(r["mean_success_rate"]) for r in by_config]
    assert means == sorted(means, reverse=True) and "by config, mean over the seeds:" in done.stdout
    best = load_run_config(out / "best_config.yaml")
    assert best.loss.entropy_coef == json.loads(by_config[0]["loss.entropy_coef"])
