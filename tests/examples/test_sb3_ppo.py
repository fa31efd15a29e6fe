"""examples/sb3_ppo.py: the PettingZoo -> SuperSuit -> Stable-Baselines3 path keeps each episode's outcome.

Needs the optional extra ``sb3`` (supersuit, stable-baselines3), which the set-up command installs.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("supersuit")
pytest.importorskip("stable_baselines3")

from env_server import make_env  # noqa: E402
from tests.env_server.tiny_maps import TINY  # noqa: E402

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "sb3_ppo.py"


def _example():  # examples/ is not a package: load the file as a module
    spec = importlib.util.spec_from_file_location("sb3_ppo", EXAMPLE)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_delivering_step_reports_success_through_the_vector_env() -> None:
    example = _example()
    venv = example.vector_env(make_env(ascii_map=TINY, max_steps=10), copies=2)
    obs = venv.reset()
    assert obs.shape == (2 * 3, 9 * 11 * 11 + 3) and obs.dtype == np.float32  # copies x agents slots
    # agent_0 stays, the two agents under the box push it up onto the goal: every box delivered in one step
    _, _, dones, infos = venv.step(np.array([0, 1, 1] * 2))
    assert dones.all()
    assert all(info["success"] is True and info["reach_rate"] == 1.0 for info in infos), infos  # not the reset's
    venv.close()


def test_ppo_trains_and_counts_every_episode() -> None:
    outcomes = _example().train("arena-1b2a-10", steps=512, copies=4, n_steps=16)
    # 512 agent-steps over 4 copies x 2 agents = 64 steps per copy, episodes of T = 30: 2 per copy
    assert len(outcomes.success) == 8 and len(outcomes.reach) == 8
    assert all(0.0 <= r <= 1.0 for r in outcomes.reach)
