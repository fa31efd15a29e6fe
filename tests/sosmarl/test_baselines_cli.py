"""A real ``sosmarl train --algo mappo`` run as a user starts it (its own local Ray); QMIX goes through the same
service in tests/actors/test_baseline_service.py (one subprocess run costs tens of seconds on 2 cores)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.sosmarl.train_runs import TINY_RUN

pytestmark = [pytest.mark.ray, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("algo", ["mappo"])
def test_sosmarl_train_algo(tmp_path: Path, algo: str) -> None:
    run_dir = tmp_path / algo
    proc = subprocess.run(
        [sys.executable, "-m", "sosmarl", "train", "--algo", algo, "--scenario", "close-1b2a-10", "--minutes", "0.2",
         "--run-dir", str(run_dir), *TINY_RUN, "--set", "rollout.num_workers=1", "--set", "limits.eval_every=0",
         "--set", "baselines.mappo.ppo_epochs=2", "--set", "baselines.qmix.warmup_transitions=32",
         "--set", "baselines.qmix.batch_rows=32"],
        cwd=ROOT, capture_output=True, text=True, timeout=400,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "final greedy evaluation" in proc.stderr
    config = (run_dir / "config.yaml").read_text()
    assert f"algorithm: {algo}" in config and "mode: none" in config
    assert (run_dir / "policy.safetensors").is_file() and list((run_dir / "checkpoints").glob("ckpt_*.pt"))
