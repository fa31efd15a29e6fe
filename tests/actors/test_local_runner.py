"""The in-process runner (no Ray): rollouts, labels, updates and evaluations in turn."""

from __future__ import annotations

from pathlib import Path

from actors.local_runner import Budget, CurvePoint, LocalRunner
from actors.run_config import load_run_config
from actors.wiring import resolve_scenario
from tests.actors.tiny_run import TINY as SERVICE_TINY

# The service tests' tiny model, with more probe requests so that few batches fill the scoring replay.
TINY = [*(k for k in SERVICE_TINY if not k.startswith("probe.request_fraction")),
        "probe.request_fraction=0.5", "limits.eval_episodes=1"]


def test_the_local_runner_trains_labels_evaluates_and_saves(tmp_path: Path) -> None:
    config = load_run_config(None, TINY)
    runner = LocalRunner(config, resolve_scenario(config))
    seen: list[tuple[CurvePoint, int]] = []
    curve = runner.run(Budget(updates=3, eval_updates=2), on_eval=lambda p, r: seen.append((p, r)))
    assert [p.updates for p in curve] == [0, 2, 3]  # before any update, every 2 updates, at the end
    assert [p for p, _ in seen] == curve and curve[-1].env_steps == 3 * 4 * 8
    assert runner.trainer.version == 3 and len(runner.trainer.replay) > 0  # the probe labelled the batches
    runner.save_policy(tmp_path / "p" / "policy.safetensors")
    assert (tmp_path / "p" / "policy.safetensors").is_file()
