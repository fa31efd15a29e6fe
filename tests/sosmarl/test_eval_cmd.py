"""``sosmarl eval``: rates with 95% intervals on a scenario's own distribution, JSON output, one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from actors.evaluation import mean_interval, wilson_interval
from learner.config import GroupingConfig, GroupingMode
from learner.policy import Policy
from learner.weights_io import save_policy
from sosmarl.cli import main
from tests.tiny import TINY_MODEL


@pytest.fixture()
def weights(tmp_path: Path) -> Path:
    path = tmp_path / "p.safetensors"
    save_policy(Policy(TINY_MODEL, GroupingConfig(mode=GroupingMode.SINGLE), seed=0), path, 7)
    return path


def test_eval_json_has_rates_and_intervals(weights: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["eval", "--checkpoint", str(weights), "--scenario", "arena-1b2a-10", "--episodes", "6",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["episodes"] == 6 and 0.0 <= out["success_rate"] <= 1.0 and 0.0 <= out["reach_rate"] <= 1.0
    lo, hi = out["success_ci95"]
    assert 0.0 <= lo <= out["success_rate"] <= hi <= 1.0
    assert out["greedy"] is True and out["scenario"] == "arena-1b2a-10"
    assert out["grouping"] == "single" and out["grouped_fraction"] == 1.0  # the grouping report (issue 23)
    assert set(out["group_horizons"]) == {"0", "5", "20"} and "group_recall" in out and "group_precision" in out


def test_eval_without_the_grouping_report(weights: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["eval", "--checkpoint", str(weights), "--scenario", "arena-1b2a-10", "--episodes", "2",
                 "--json", "--no-groups"]) == 0
    assert "grouping" not in json.loads(capsys.readouterr().out)


def test_eval_table_and_sampling(weights: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["eval", "--checkpoint", str(weights), "--scenario", "close-1b2a-10", "--episodes", "4",
                 "--sample", "--seed", "5"]) == 0
    text = capsys.readouterr().out
    assert "success rate" in text and "95% CI" in text and "sampled" in text
    assert "grouping       single: 100.0% of agent-steps" in text and "group recall" in text and "h=20" in text


@pytest.mark.parametrize(
    ("extra", "needle"),
    [(["--scenario", "nope"], "unknown scenario"), (["--scenario", "close-1b2a-10", "--episodes", "0"], "--episodes")],
)
def test_eval_errors_are_one_line(weights: Path, capsys: pytest.CaptureFixture[str], extra: list[str],
                                  needle: str) -> None:
    assert main(["eval", "--checkpoint", str(weights), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and needle in err[0]


def test_eval_rejects_a_file_that_is_no_policy(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x05\x00\x00\x00\x00\x00\x00\x00{}")
    assert main(["eval", "--checkpoint", str(bad), "--scenario", "close-1b2a-10"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ")


def test_intervals() -> None:
    lo, hi = wilson_interval(0, 100)
    assert lo == 0.0 and 0.02 < hi < 0.05  # the rule of three, roughly
    lo, hi = wilson_interval(100, 100)
    assert hi == pytest.approx(1.0) and 0.95 < lo < 0.98
    import numpy as np

    lo, hi = mean_interval(np.array([1.0, 3.0]))
    assert lo < 2.0 < hi
