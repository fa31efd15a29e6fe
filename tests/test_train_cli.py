"""``sosmarl train`` rejects bad input with one line and exit status 2, before starting Ray."""

from __future__ import annotations

from pathlib import Path

import pytest

from sosmarl.cli import main


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--set", "rollout.bogus=1"], "bogus"),
        (["--set", "rollout.envs_per_worker=many"], "expected an int"),
        (["--set", "rollout.envs_per_worker=0"], "envs_per_worker must be >= 1"),
        (["--steps", "0"], "--steps must be >= 1"),
        (["--scenario", "close-2b4a-31"], "unknown scenario"),
        (["--set", "scenario_set=[max_stepz=3]"], "unknown scenario setting"),
        (["--set", "probe.labels.neighbour_distance=5"], "must equal grouping.neighbour_distance"),
    ],
)
def test_bad_train_input_is_one_line(argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["train", "--run-dir", str(tmp_path / "run"), *argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and err[0].startswith("error: ") and message in err[0]
    assert not (tmp_path / "run").exists()  # nothing written for a rejected run


def test_resume_needs_a_run_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", "--resume", str(tmp_path)]) == 2
    assert "not a run directory" in capsys.readouterr().err


def test_config_file_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("rollout:\n  num_workerz: 2\n")
    assert main(["train", "--config", str(bad), "--run-dir", str(tmp_path / "r")]) == 2
    assert "num_workerz" in capsys.readouterr().err
