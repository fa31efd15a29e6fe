"""PettingZoo ``ParallelEnv`` over one copy (E = 1) of the vectorized core.

Agents are ``agent_0 .. agent_{N-1}`` (reading order of an ASCII map's ``A``
cells). Every agent gets the same team reward. Each agent observes a Dict:
``grid`` uint8 [C, 11, 11] (0/1 maps, C = 3 + 2x) and ``box_mask`` int8 [x]
(1 where box slot j holds a real box). When the episode ends (every box
delivered, or the step limit reached) ``agents`` becomes empty, as PettingZoo
expects; ``reset()`` starts the next episode.

Besides the PettingZoo API the env offers array-level access for code that
does not want per-agent dicts (the Gymnasium wrapper, benchmarks, the
renderer): ``begin_episode``, ``observe_joint``, ``step_joint``, and the
positions of agents and boxes.
"""

from __future__ import annotations

import operator
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from env_server.backend import EnvBackend
from env_server.constants import NUM_ACTIONS, UNREACHABLE, WINDOW, Mode
from env_server.core import BoxPushCore
from env_server.errors import BoxPushError
from env_server.layout import Layout
from env_server.render import GroupTriple, render_state
from env_server.state import GlobalState

AgentObs = dict[str, np.ndarray]
StepInfo = dict[str, Any]


class BoxPushParallelEnv(ParallelEnv[str, AgentObs, int]):
    """The box-pushing world as a PettingZoo parallel environment."""

    metadata = {"name": "boxpush_v0", "render_modes": ["rgb_array"], "render_fps": 5, "is_parallelizable": True}

    def __init__(
        self,
        layout: Layout,
        *,
        mode: Mode | str = Mode.CLOSE,
        max_steps: int,
        obs_boxes: int = 3,
        seed: int | None = None,
        render_mode: str | None = None,
        name: str = "boxpush",
        core: EnvBackend | None = None,
        far_boxes: bool = False,
    ) -> None:
        if isinstance(obs_boxes, int) and obs_boxes < 1:  # other bad values are the core's to reject
            raise BoxPushError(f"obs_boxes must be >= 1 for the PettingZoo env (box_mask is MultiBinary(x)), got {obs_boxes}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise BoxPushError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.layout = layout
        self.name = name  # the scenario's name, for captions and logs
        self.max_steps = max_steps  # step limit T: the episode is truncated after T steps
        self.render_mode = render_mode
        # ``core``: another world of one copy, e.g. a remote one (``env_server.client.remote_parallel_env``)
        self.core: EnvBackend = core if core is not None else BoxPushCore(
            layout, n_envs=1, mode=mode, max_steps=max_steps, obs_boxes=obs_boxes, seed=seed, far_boxes=far_boxes
        )
        n, m = layout.n_agents, layout.n_boxes
        channels = 3 + 2 * obs_boxes
        self.possible_agents: list[str] = [f"agent_{i}" for i in range(n)]
        self.agents: list[str] = []
        self._index = {name: i for i, name in enumerate(self.possible_agents)}
        self._name_set = frozenset(self.possible_agents)
        self._gather = operator.itemgetter(*self.possible_agents)  # dict -> tuple in agent order, in C
        self.observation_spaces = {
            a: spaces.Dict(
                {
                    "grid": spaces.Box(0, 1, (channels, WINDOW, WINDOW), np.uint8),
                    "box_mask": spaces.MultiBinary(obs_boxes),
                }
            )
            for a in self.possible_agents
        }
        self.action_spaces = {a: spaces.Discrete(NUM_ACTIONS) for a in self.possible_agents}
        self.state_space = spaces.Box(0, UNREACHABLE, (3 * n + 4 * m,), np.int32)
        self._episode_over = True

    # ------------------------------------------------------------------ PettingZoo API

    def observation_space(self, agent: str) -> spaces.Space:
        return self.observation_spaces[self._known(agent)]

    def action_space(self, agent: str) -> spaces.Space:
        return self.action_spaces[self._known(agent)]

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict[str, AgentObs], dict[str, StepInfo]]:
        """Start an episode (placements from ``seed`` when given); ``options`` are accepted and unused.

        The reset infos are empty dicts, as in PettingZoo's own envs: the outcome keys (``success``,
        ``reach_rate``, ``steps``) belong to step infos. SuperSuit's vector envs merge the next
        episode's reset info into the info of the step that ended an episode, so outcome keys here
        would overwrite the delivering step's ``success True`` with the new episode's ``False``.
        """
        self.begin_episode(seed)
        return self._per_agent_obs(), {a: {} for a in self.agents}

    def step(
        self, actions: dict[str, int]
    ) -> tuple[
        dict[str, AgentObs], dict[str, float], dict[str, bool], dict[str, bool], dict[str, StepInfo]
    ]:
        joint = self.actions_array(actions)
        live = self.agents
        reward, terminated, truncated, info = self.step_joint(joint)
        obs = self._per_agent_obs(live)
        rewards = dict.fromkeys(live, reward)
        terminations = dict.fromkeys(live, terminated)
        truncations = dict.fromkeys(live, truncated)
        infos = {a: dict(info) for a in live}
        return obs, rewards, terminations, truncations, infos

    def render(self, groups: GroupTriple | None = None) -> np.ndarray:
        """RGB uint8 [H*s, W*s, 3] of the current state; ``groups`` adds the group overlay."""
        if self.render_mode != "rgb_array":
            raise BoxPushError("render() needs the env to be made with render_mode='rgb_array'")
        return render_state(self.layout, self.agent_positions(), self.box_positions(), self.boxes_delivered(), groups)

    def state(self) -> np.ndarray:
        """Global state, int32 [3N + 4M]: agent rows/cols (N*2), last actions (N),
        box anchors (M*2), delivered flags (M), box potentials (M, 0 once delivered)."""
        s = self.global_state()
        return np.concatenate(
            [
                s.agent_pos[0].reshape(-1),
                s.last_action[0],
                s.box_pos[0].reshape(-1),
                s.delivered[0],
                s.potential[0],
            ]
        ).astype(np.int32)

    def close(self) -> None:
        """Release the world (a remote one's environment and channel; nothing for an in-process core)."""
        self.core.close()

    # ------------------------------------------------------------------ array-level API

    def begin_episode(self, seed: int | None = None) -> None:
        """Start an episode: the core's placements are redrawn (from ``seed`` when given)."""
        self.core.reset(seed=seed)
        self.agents = self.possible_agents[:]
        self._episode_over = False

    def observe_joint(self) -> tuple[np.ndarray, np.ndarray]:
        """(grid uint8 [N, C, 11, 11], box_mask int8 [N, x]) of the current state, freshly allocated."""
        obs = self.core.observe()  # without ``out`` the core allocates new arrays: safe to hand out
        return obs.grid[0], obs.box_mask[0].astype(np.int8)

    def step_joint(self, actions: np.ndarray) -> tuple[float, bool, bool, StepInfo]:
        """Step under the joint action int [N] (``check_joint_actions`` gives the clearest errors).

        Returns (team reward, terminated, truncated, info) and empties
        ``agents`` when the episode ends.
        """
        if self._episode_over:
            raise BoxPushError("the episode is over (or was never started): call reset() first")
        result = self.core.step(actions[None, :])
        terminated = bool(result.terminated[0])
        truncated = bool(result.truncated[0])
        if terminated or truncated:
            self._episode_over = True
            self.agents = []
        info = _info(bool(result.success[0]), float(result.reach_rate[0]), int(result.steps[0]))
        return float(result.reward[0]), terminated, truncated, info

    def actions_array(self, actions: dict[str, int]) -> np.ndarray:
        """int8 [N] joint action from a per-agent dict; BoxPushError names what is wrong."""
        if self._episode_over:
            raise BoxPushError("the episode is over (or was never started): call reset() first")
        if not isinstance(actions, dict):
            raise BoxPushError(f"actions must be a dict of agent name -> action, got {type(actions).__name__}")
        # every agent is live until the episode ends, so "live agents" is all of them here
        if actions.keys() != self._name_set:
            missing = [a for a in self.agents if a not in actions]
            unknown = [a for a in actions if a not in self._index]
            raise BoxPushError(
                f"actions must give exactly one action for every live agent; missing {missing[:5]}"
                + (f", unknown {unknown[:5]}" if unknown else "")
            )
        values = self._gather(actions)
        joint = np.array(values if isinstance(values, tuple) else (values,))  # itemgetter of one name gives a bare value
        if joint.ndim != 1:
            raise BoxPushError(f"each action must be a single integer in 0..{NUM_ACTIONS - 1}, got arrays of shape {joint.shape[1:]}")
        return check_joint_actions(joint, len(self.possible_agents))

    def global_state(self) -> GlobalState:
        """The structured global state (S_agent and S_env) of the core, E = 1."""
        return self.core.state()

    def agent_positions(self) -> np.ndarray:
        """int64 [N, 2] agent cells (row, col)."""
        return self.core.state().agent_pos[0].astype(np.int64)

    def box_positions(self) -> np.ndarray:
        """int64 [M, 2] box anchors (top-left cells); meaningless for delivered boxes."""
        return self.core.state().box_pos[0].astype(np.int64)

    def boxes_delivered(self) -> np.ndarray:
        """bool [M] True for boxes already delivered (and removed from the map)."""
        return self.core.state().delivered[0].astype(bool)

    def episode_info(self) -> StepInfo:
        """The info dict of the current state: success, reach_rate, steps."""
        delivered = self.boxes_delivered()
        return _info(bool(delivered.all()), float(delivered.mean()), self.steps)

    @property
    def steps(self) -> int:
        """Steps taken in the current episode."""
        return int(self.core.steps[0])

    # ------------------------------------------------------------------ helpers

    def _known(self, agent: str) -> str:
        if agent not in self._index:
            raise BoxPushError(f"unknown agent {agent!r}; agents are agent_0..agent_{len(self.possible_agents) - 1}")
        return agent

    def _per_agent_obs(self, agents: list[str] | None = None) -> dict[str, AgentObs]:
        """Per-agent views of one fresh joint observation; ``agents`` is every agent (they end together)."""
        grid, mask = self.observe_joint()
        names = self.agents if agents is None else agents
        # list() splits the arrays into per-agent views in C, faster than indexing one by one
        return {a: {"grid": g, "box_mask": b} for a, g, b in zip(names, list(grid), list(mask))}


def check_joint_actions(joint: np.ndarray, n_agents: int) -> np.ndarray:
    """int8 [N] copy of a joint action after checking shape, dtype and range; BoxPushError otherwise."""
    joint = np.asarray(joint)
    if joint.shape != (n_agents,):
        raise BoxPushError(f"joint action must have shape ({n_agents},), one action per agent, got shape {joint.shape}")
    if not np.issubdtype(joint.dtype, np.integer):
        raise BoxPushError(f"actions must be integers in 0..{NUM_ACTIONS - 1}, got dtype {joint.dtype}")
    if n_agents and (joint.min() < 0 or joint.max() >= NUM_ACTIONS):
        i = int(np.flatnonzero((joint < 0) | (joint >= NUM_ACTIONS))[0])
        raise BoxPushError(f"action {int(joint[i])} of agent_{i} is out of range 0..{NUM_ACTIONS - 1}")
    return joint.astype(np.int8)  # the core's own action dtype: no second conversion there


def _info(success: bool, reach_rate: float, steps: int) -> StepInfo:
    """The per-agent info dict: every box delivered, delivered / all boxes, steps taken."""
    return {"success": success, "reach_rate": reach_rate, "steps": steps}
