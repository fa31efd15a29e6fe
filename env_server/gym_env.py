"""Gymnasium ``BoxPush-v0``: the whole team as one single-agent env.

The action is the joint action, ``MultiDiscrete([5] * N)``; the observation is
every agent's observation stacked, Dict ``grid`` uint8 [N, C, 11, 11] and
``box_mask`` int8 [N, x]; the reward is the team reward.

Importing ``env_server`` registers the id (``env_server.registration``), so::

    import env_server
    env = gymnasium.make("BoxPush-v0", scenario="close-2b4a-30", seed=0)
    env = gymnasium.make("env_server:BoxPush-v0", scenario="close-2b4a-30", seed=0)  # no import needed
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from env_server.constants import NUM_ACTIONS, Mode
from env_server.factory import DEFAULT_OBS_BOXES, make_env
from env_server.pz_env import StepInfo, check_joint_actions
from env_server.registration import ENV_ID, register_envs
from env_server.scenarios import Scenario

__all__ = ["ENV_ID", "BoxPushGymEnv", "JointObs", "register_envs"]

JointObs = dict[str, np.ndarray]


class BoxPushGymEnv(gymnasium.Env[JointObs, np.ndarray]):
    """The box-pushing world with one joint action per step; arguments as ``env_server.make_env``."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}

    def __init__(
        self,
        scenario: str | Scenario | None = None,
        *,
        ascii_map: str | Path | None = None,
        mode: str | Mode | None = None,
        seed: int | None = None,
        render_mode: str | None = None,
        obs_boxes: int = DEFAULT_OBS_BOXES,
        **overrides: object,
    ) -> None:
        self.multi = make_env(
            scenario,
            ascii_map=ascii_map,
            mode=mode,
            seed=seed,
            render_mode=render_mode,
            obs_boxes=obs_boxes,
            **overrides,
        )
        self.render_mode = render_mode
        n = len(self.multi.possible_agents)
        one = self.multi.observation_space(self.multi.possible_agents[0])
        self.action_space = spaces.MultiDiscrete(np.full(n, NUM_ACTIONS, dtype=np.int64))
        self.observation_space = spaces.Dict(
            {
                "grid": spaces.Box(0, 1, (n, *one["grid"].shape), np.uint8),
                "box_mask": spaces.MultiBinary((n, obs_boxes)),
            }
        )

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[JointObs, StepInfo]:
        super().reset(seed=seed)
        self.multi.begin_episode(seed)
        return self._obs(), {}  # outcome keys only in step infos, as in the PettingZoo env (its reset)

    def step(self, action: np.ndarray) -> tuple[JointObs, float, bool, bool, StepInfo]:
        joint = check_joint_actions(action, len(self.multi.possible_agents))
        reward, terminated, truncated, info = self.multi.step_joint(joint)
        return self._obs(), reward, terminated, truncated, info

    def render(self) -> np.ndarray:  # type: ignore[override]
        return self.multi.render()

    def _obs(self) -> JointObs:
        grid, mask = self.multi.observe_joint()
        return {"grid": grid, "box_mask": mask}
