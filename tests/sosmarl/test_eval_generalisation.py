"""Generalisation (paper Table III): ``sosmarl eval`` plays any scenario with the policy's observation shape,
for SOS-MARL and for a QMIX policy that acts on its Q-values (its acting rule travels with the weights)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from learner.config import GroupingConfig, GroupingMode
from learner.policy import Policy
from learner.weights_io import load_policy, save_policy
from sosmarl.cli import main
from tests.tiny import TINY_MODEL


@pytest.mark.parametrize("q_acting", [False, True])
def test_a_small_map_policy_plays_100_agents_on_100x100(tmp_path: Path, q_acting: bool,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    policy = Policy(TINY_MODEL, GroupingConfig(mode=GroupingMode.NONE if q_acting else GroupingMode.AUTO), seed=0)
    if q_acting:
        policy.q_epsilon = 0.05
    path = tmp_path / "p.safetensors"
    save_policy(policy, path, 3)
    assert (load_policy(path)[0].q_epsilon is not None) == q_acting
    assert main(["eval", "--checkpoint", str(path), "--scenario", "close-50b100a-100", "--episodes", "1",
                 "--set", "max_steps=3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["scenario"].startswith("close-50b100a-100") and out["episodes"] == 1 and out["mean_length"] == 3


def test_a_qmix_learner_checkpoint_acts_on_q(tmp_path: Path) -> None:
    """``sosmarl eval`` / ``render`` of a run still in progress read its learner checkpoint: a QMIX run's acts on Q."""
    from actors.run_config import load_run_config
    from actors.run_dir import RunDirectory
    from learner.checkpoint import save_checkpoint
    from learner.config import to_dict
    from sosmarl.policy_files import load_policy

    sets = [f"model.{k}={v}" for k, v in to_dict(TINY_MODEL).items() if v is not None]  # None: the default
    for algo in ("qmix", "mappo"):
        config = load_run_config(None, [*sets, f"algorithm={algo}", "grouping.mode=none", "probe.num_workers=0"])
        run_dir = RunDirectory(tmp_path / algo)
        run_dir.create(config)
        policy = Policy(config.model, config.grouping)
        save_checkpoint({"learner": {"policy": policy.state_dict()}}, run_dir.checkpoints / "ckpt_000000001.pt")
        assert (load_policy(run_dir.root).q_epsilon is not None) == (algo == "qmix")
