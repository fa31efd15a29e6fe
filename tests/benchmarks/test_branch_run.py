"""benchmarks/branch_run.py: a branch holds the run as it stood after its update N, and nothing later."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.benchmarks.scripts import load_script

branch_run = load_script("branch_run")


def _run(root: Path) -> Path:
    run = root / "src"
    (run / "checkpoints").mkdir(parents=True)
    (run / "config.yaml").write_text("scenario: close-2b4a-14\n")
    for update in (20, 40, 60):
        (run / "checkpoints" / f"ckpt_{update:09d}.pt").write_bytes(bytes([update]))
    (run / "metrics.jsonl").write_text("".join(json.dumps({"updates": u, "env_steps": 1024 * u}) + "\n"
                                               for u in range(1, 61)))
    (run / "eval.jsonl").write_text("".join(json.dumps({"version": v, "success_rate": v / 100}) + "\n"
                                            for v in (20, 40, 60)))
    return run


def test_a_branch_keeps_the_checkpoints_and_records_up_to_its_update(tmp_path: Path) -> None:
    source = _run(tmp_path)
    target = tmp_path / "branch"
    copied = branch_run.branch(source, target, 40)
    assert [p.name for p in copied] == ["ckpt_000000020.pt", "ckpt_000000040.pt"]
    assert (target / "checkpoints" / "ckpt_000000040.pt").read_bytes() == bytes([40])
    assert not (target / "checkpoints" / "ckpt_000000060.pt").exists()
    assert (target / "config.yaml").read_text() == "scenario: close-2b4a-14\n"
    metrics = [json.loads(line) for line in (target / "metrics.jsonl").read_text().splitlines()]
    assert [m["updates"] for m in metrics] == list(range(1, 41))
    evals = [json.loads(line)["version"] for line in (target / "eval.jsonl").read_text().splitlines()]
    assert evals == [20, 40]
    assert len((source / "metrics.jsonl").read_text().splitlines()) == 60  # the original is untouched


def test_a_branch_needs_the_checkpoint_and_a_new_directory(tmp_path: Path) -> None:
    source = _run(tmp_path)
    with pytest.raises(SystemExit, match="no checkpoint of update 30"):
        branch_run.branch(source, tmp_path / "b1", 30)
    (tmp_path / "b2").mkdir()
    with pytest.raises(SystemExit, match="exists"):
        branch_run.branch(source, tmp_path / "b2", 40)
