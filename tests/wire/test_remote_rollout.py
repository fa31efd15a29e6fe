"""Rollout workers stepping environments on an env server: the same batches as in-process, and a whole
training run through the service with ``rollout.env_address``."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch

from actors.rollout import RolloutSettings, RolloutWorker
from actors.run_config import load_run_config
from actors.run_dir import RunDirectory
from actors.wiring import run_training
from env_server.grpc_server import EnvServer
from env_server.scenarios import apply_overrides, get_scenario
from learner.checkpoint import latest_checkpoint
from learner.config import GroupingConfig, ModelConfig
from serving.holder import PolicyHolder, ServedPolicy
from serving.updaters import RunWatcher
from sosmarl.commands.serve_policy_cmd import load_versioned
from tests.tiny import TINY_MODEL_SETS

TINY_MODEL = ModelConfig(embed_dim=16, num_heads=2, env_cnn_channels=(4, 8), box_cnn_channels=(4, 8),
                         state_dim=16, mixer_hidden=8, scoring_hidden=8)
TINY_RUN = [
    "scenario=close-1b2a-10",
    *TINY_MODEL_SETS,
    "rollout.num_workers=1", "rollout.envs_per_worker=4", "rollout.length=8",
    "learner.epochs=1", "learner.minibatches=1", "probe.num_workers=0",
    "limits.env_steps=128", "limits.checkpoint_every=2", "limits.eval_every=0", "limits.eval_episodes=2",
]


def test_remote_rollout_batches_equal_in_process_batches(target: str) -> None:
    scenario = apply_overrides(get_scenario("close-1b2a-10"), ["max_steps=30"])
    settings = RolloutSettings(n_envs=3, rollout_length=40, seed=11, map_seed=0, probe_fraction=0.1)
    torch.manual_seed(0)  # the networks' initial weights come from torch's global generator
    local = RolloutWorker(0, scenario, settings, TINY_MODEL, GroupingConfig())
    torch.manual_seed(0)
    remote = RolloutWorker(0, scenario, dataclasses.replace(settings, env_address=target), TINY_MODEL,
                           GroupingConfig())
    try:
        finished = 0
        for _ in range(2):  # 80 steps of T = 30-step episodes: finished copies are reset through the wire too
            (a, probes_a), (b, probes_b) = local.rollout_with_probes(), remote.rollout_with_probes()
            for field in dataclasses.fields(a):
                x, y = getattr(a, field.name), getattr(b, field.name)
                if isinstance(x, np.ndarray):
                    assert np.array_equal(x, y), field.name
            assert np.array_equal(a.episodes.returns, b.episodes.returns)
            assert [p.key for p in probes_a] == [p.key for p in probes_b]
            finished += len(a.episodes.returns)
        assert finished >= 6
    finally:
        remote.close()


def test_training_runs_against_a_remote_environment_server(
    ray_cluster: object, env_server: EnvServer, target: str, tmp_path: Path
) -> None:
    created, stepped = env_server.registry.created, env_server.registry.stepped_copies
    config = load_run_config(None, [*TINY_RUN, f"rollout.env_address={target}"])
    run_dir = RunDirectory(tmp_path / "remote")
    run_dir.create(config)
    progress = run_training(config, run_dir)
    assert progress.updates >= 4 and progress.env_steps >= 128
    assert env_server.registry.created - created == 1  # the rollout worker created its copies on the server
    # every step the learner consumed was stepped on the server (workers may have stepped a batch more)
    assert env_server.registry.stepped_copies - stepped >= progress.env_steps
    _, version = load_versioned(run_dir.root)  # the run's newest policy file, as serve-policy loads it
    assert version >= 1
    newest = latest_checkpoint(run_dir.checkpoints)
    assert newest is not None
    policy, ckpt_version = load_versioned(newest)  # a learner checkpoint: sizes from the run's config.yaml
    assert 1 <= ckpt_version <= version
    # serve-policy --watch on this run: a server holding an older version swaps in the run's newest one
    holder = PolicyHolder(ServedPolicy(policy, 0, "initial"))
    assert RunWatcher(holder, run_dir.root, load_versioned, log=lambda line: None).poll()
    assert holder.current.version == max(version, ckpt_version)
