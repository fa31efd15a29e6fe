"""The box-pushing world of SOS-MARL: vectorized core, maps, scenarios, PettingZoo/Gymnasium envs, rendering.

Importing ``env_server`` (or one of its small modules such as
``env_server.constants``) loads nothing heavy: the names below are imported
from their modules on first use, so the learner can read constants without
pulling in PettingZoo, Pillow or the numba kernels. The one side effect is
the ecosystem's: ``BoxPush-v0`` is registered with Gymnasium
(``env_server.registration``; an id and an entry-point string, nothing is built).

    import env_server
    env = env_server.make_env("close-2b4a-30", seed=0)
    env = gymnasium.make("BoxPush-v0", scenario="close-2b4a-30", seed=0)
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from env_server.registration import register_envs

if TYPE_CHECKING:
    from env_server.constants import ACTION_DELTAS, NUM_ACTIONS, WINDOW, Mode
    from env_server.core import BoxPushCore
    from env_server.errors import BoxPushError
    from env_server.factory import make_env
    from env_server.gym_env import BoxPushGymEnv
    from env_server.layout import Layout
    from env_server.pz_env import BoxPushParallelEnv
    from env_server.render import render_state, save_gif, save_png
    from env_server.scenarios import Scenario, apply_overrides, build_layout, get_scenario, list_scenarios
    from env_server.state import BranchResult, EnvState, GlobalState, Observation, StepResult

_HOME = {
    "ACTION_DELTAS": "env_server.constants",
    "NUM_ACTIONS": "env_server.constants",
    "WINDOW": "env_server.constants",
    "Mode": "env_server.constants",
    "BoxPushCore": "env_server.core",
    "BoxPushError": "env_server.errors",
    "make_env": "env_server.factory",
    "BoxPushGymEnv": "env_server.gym_env",
    "Layout": "env_server.layout",
    "BoxPushParallelEnv": "env_server.pz_env",
    "render_state": "env_server.render",
    "save_gif": "env_server.render",
    "save_png": "env_server.render",
    "Scenario": "env_server.scenarios",
    "apply_overrides": "env_server.scenarios",
    "build_layout": "env_server.scenarios",
    "get_scenario": "env_server.scenarios",
    "list_scenarios": "env_server.scenarios",
    "BranchResult": "env_server.state",
    "EnvState": "env_server.state",
    "GlobalState": "env_server.state",
    "Observation": "env_server.state",
    "StepResult": "env_server.state",
}
"""Public name -> the module that defines it (PEP 562 lazy attributes)."""

__all__ = sorted([*_HOME, "register_envs"])

register_envs()


def __getattr__(name: str) -> Any:
    home = _HOME.get(name)
    if home is None:
        raise AttributeError(f"module 'env_server' has no attribute {name!r}")
    value = getattr(importlib.import_module(home), name)
    globals()[name] = value  # later look-ups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_HOME))
