"""benchmarks/curriculum_check.py: the push plan of curriculum starts, and the report of a policy that pushes up."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from learner.weights_io import save_policy
from tests.benchmarks.scripts import load_script
from tests.tiny import always_up_policy

curriculum_check = load_script("curriculum_check")


def test_the_push_plan_of_level_zero_starts_wins_every_one_at_once() -> None:
    core = curriculum_check.curriculum_starts("close-2b4a-14", 0, 0, 64, 0, 3, seed=1)
    pushes, walk, actions = curriculum_check.push_plan(core)
    assert (pushes == 1).all() and (walk == 0).all()  # level 0: one push, the pushers in place
    assert (actions > 0).all()  # every agent stands on a push cell
    assert core.step(actions).success.all()


def test_level_one_starts_are_at_most_two_pushes_and_one_step_off() -> None:
    core = curriculum_check.curriculum_starts("close-1b2a-10", 0, 1, 64, 4, 3, seed=2)
    pushes, walk, actions = curriculum_check.push_plan(core)
    assert set(np.unique(pushes)) <= {1, 2} and walk.max() <= 2  # each of the two pushers within radius 1
    assert (core.steps == core.max_steps - 4 - 6).all()  # the horizon of level 1: 4 + 6 steps


def test_the_report_of_a_policy_that_always_pushes_up(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "up.safetensors"
    save_policy(always_up_policy(), path, version=1)
    assert curriculum_check.main(["--scenario", "close-1b2a-10", "--level", "0", "--starts", "64",
                                  "--checkpoint", str(path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("level 0 greedy: episodes won") and any(line.startswith("level 0 sampled") for line in lines)
    won = float(lines[0].split("episodes won ")[1].split(",")[0])
    assert 0.0 < won < 1.0  # the starts whose best push is up are won, the others not
