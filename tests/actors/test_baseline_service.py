"""MAPPO and QMIX through the training service on the session's Ray cluster: the same workers, weight
store, evaluation, checkpoints and resume as SOS-MARL."""

from __future__ import annotations

from pathlib import Path

import pytest

from actors.run_config import Algorithm, load_run_config
from actors.run_dir import RunDirectory
from actors.wiring import run_training
from learner.checkpoint import latest_checkpoint, load_checkpoint, readable_checkpoint
from learner.weights_io import load_policy
from tests.actors.tiny_run import TINY

BASELINE = ["grouping.mode=none", "probe.num_workers=0", "baselines.mappo.ppo_epochs=2",
            "baselines.qmix.replay_transitions=200", "baselines.qmix.warmup_transitions=64",
            "baselines.qmix.batch_rows=32", "baselines.qmix.replay_ratio=1.0",
            "baselines.qmix.epsilon_anneal_steps=1000", "baselines.qmix.target_update_episodes=3"]


@pytest.mark.parametrize("algo", ["mappo", "qmix"])
def test_baseline_trains_evaluates_and_resumes(ray_cluster: object, tmp_path: Path, algo: str) -> None:
    config = load_run_config(None, [*TINY, *BASELINE, f"algorithm={algo}", "limits.env_steps=192", "limits.eval_every=0"])
    assert config.algorithm is Algorithm(algo)
    run_dir = RunDirectory(tmp_path / algo)
    run_dir.create(config)
    progress = run_training(config, run_dir)
    assert progress.updates >= 6 and progress.worker_version >= 1 and progress.env_steps >= 192
    assert progress.last_eval is not None and run_dir.read_jsonl("eval.jsonl")
    records = run_dir.read_jsonl("metrics.jsonl")
    expected = {"actor", "value", "entropy"} if algo == "mappo" else {"td", "epsilon"}
    assert expected <= set(records[-1]["losses"])
    policy, _ = load_policy(run_dir.policy_path)
    assert (policy.q_epsilon is not None) == (algo == "qmix")
    ckpt = latest_checkpoint(run_dir.checkpoints)
    assert ckpt is not None and load_checkpoint(ckpt)["learner"]["algorithm"] == algo
    if algo == "qmix":  # resume: the learner's state, with the env steps of its epsilon schedule, continues
        more = load_run_config(None, [*TINY, *BASELINE, f"algorithm={algo}", "limits.env_steps=256",
                                      "limits.eval_every=0"])
        resumed = run_training(more, run_dir, resume_from=readable_checkpoint(run_dir.checkpoints)[0])
        assert resumed.updates > progress.updates and resumed.env_steps >= 256
        final = latest_checkpoint(run_dir.checkpoints)
        assert final is not None and load_checkpoint(final)["learner"]["env_steps"] >= 256
