"""The progress record of a run (metrics.jsonl) stays plain JSON once an evaluation has per-episode arrays."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from actors.evaluation import EvalResult
from actors.run_dir import RunDirectory
from actors.wiring import Progress


def test_progress_with_an_evaluation_is_json(tmp_path) -> None:
    result = EvalResult(3, 4, 0.5, 0.5, 1.0, 20.0, np.array([True, False, True, False]),
                        np.array([1.0, 0.0, 1.0, 0.0], np.float32), np.array([10, 30, 12, 30], np.int32))
    progress = Progress()
    progress.last_eval = result
    record = json.loads(json.dumps(progress.as_dict(), default=float))
    assert record["eval"]["success_rate"] == 0.5 and record["eval"]["mean_steps_to_finish"] == 11.0
    run_dir = RunDirectory(tmp_path / "run")
    run_dir.root.mkdir()
    run_dir.append_metrics(progress.as_dict())
    run_dir.append_eval(result, 100, 2.0)
    assert run_dir.read_jsonl("eval.jsonl")[0]["success_ci95"][1] > 0.5


def test_resume_drops_the_records_past_the_checkpoint(tmp_path: Path) -> None:
    from actors.run_config import load_run_config
    from actors.run_dir import RunDirectory

    run_dir = RunDirectory(tmp_path / "run")
    run_dir.create(load_run_config(None))
    for updates in range(1, 8):
        run_dir.append_metrics({"updates": updates, "env_steps": 100 * updates})
    (run_dir.root / "eval.jsonl").write_text("".join(f'{{"env_steps": {s}, "success_rate": 0.5}}\n' for s in (200, 400, 700)))
    run_dir.drop_records_after(updates=4, env_steps=400)
    assert [r["updates"] for r in run_dir.read_jsonl("metrics.jsonl")] == [1, 2, 3, 4]
    assert [r["env_steps"] for r in run_dir.read_jsonl("eval.jsonl")] == [200, 400]


def test_a_resumed_run_starts_its_workers_curriculum_where_it_stood(tmp_path: Path) -> None:
    from actors.curriculum import StartCurriculum
    from actors.run_config import load_run_config
    from actors.wiring import resumed_rollout_config
    from env_server.core import BoxPushCore
    from env_server.scenarios import build_layout, get_scenario

    config = load_run_config(None, ["scenario=close-1b2a-10"])
    run_dir = RunDirectory(tmp_path / "run")
    run_dir.create(config)
    radii = [0, 0, 3, 3, 5, -1, -1, -1]  # the curriculum ended at update 6
    for updates, radius in enumerate(radii, start=1):
        run_dir.append_metrics({"updates": updates, "env_steps": 100 * updates, "curriculum_radius": radius})
    assert resumed_rollout_config(config, run_dir, None) is config
    at_4 = resumed_rollout_config(config, run_dir, run_dir.checkpoints / "ckpt_000000004.pt")
    assert at_4.explore.start_radius == 3 and config.explore.start_radius == 0 and at_4.learner == config.learner
    at_7 = resumed_rollout_config(config, run_dir, run_dir.checkpoints / "ckpt_000000007.pt")
    scenario = get_scenario("close-1b2a-10")
    core = BoxPushCore(build_layout(scenario, 0), n_envs=2, mode="close", max_steps=scenario.max_steps)
    curriculum = StartCurriculum(at_7.explore, core, seed=0)
    assert curriculum.radius == curriculum.max_radius and not curriculum.active  # ended, capped at the full radius
    assert StartCurriculum(at_4.explore, core, seed=0).radius == 3
    assert run_dir.curriculum_radius_at(0) is None
