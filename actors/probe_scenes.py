"""Hand-made scenes whose counterfactual labels are known (issue 4's checks, docs/PROBE.md "What the labels mean").

Each scene is an ASCII map (agents numbered in reading order) in close mode
with a scripted joint action per step; -1 in a script is a random action,
drawn from the seed, so one scene gives many different episodes. The tests
check the labels of these scenes, the scoring-update test and the benchmark
train the scoring networks on them. ``record_scene`` steps a core through a
script; ``window_requests`` cuts the sliding windows a rollout worker would
send.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from actors.probe_types import ProbeRequest
from env_server.ascii_map import parse_ascii
from env_server.constants import NUM_ACTIONS, Mode
from env_server.core import BoxPushCore
from env_server.layout import Layout
from env_server.state import EnvState
from learner.config import ConfigError

__all__ = ["APPROACH", "PUSH_PAIR", "SCENES", "STANDING", "TWO_BOXES", "Scene", "record_scene", "window_requests"]

STAY, UP, DOWN, LEFT, RIGHT = range(NUM_ACTIONS)
RANDOM = -1
"""Script entry: a uniformly random action."""


@dataclass(frozen=True)
class Scene:
    """A hand-made map and a scripted joint action per step."""

    name: str
    """What the scene shows."""
    text: str
    """The ASCII map (legend in env_server.ascii_map)."""
    script: tuple[tuple[int, ...], ...]
    """[T][N]: the action of every agent at every step; RANDOM (-1) draws one."""
    mode: Mode = Mode.CLOSE
    """Push rule of the scene."""

    @property
    def layout(self) -> Layout:
        return parse_ascii(self.text)

    @property
    def steps(self) -> int:
        return len(self.script)


PUSH_PAIR = Scene(
    name="two agents push one box up to the goal; agent 2 walks at random far from it",
    text="""
################
#....GG........#
#..............#
#..............#
#..............#
#..............#
#....BB........#
#....BB........#
#....AA........#
#..............#
#..............#
#.............A#
################
""",
    script=((UP, UP, RANDOM),) * 9,
)

APPROACH = Scene(
    name="agent 0 pushes up alone behind the box while agent 1 walks to the other pusher cell; then both push",
    text="""
##############
#......G.....#
#............#
#............#
#............#
#.....BB.....#
#.....BB.....#
#.....A......#
#.........A..#
#............#
#............#
#..........A.#
##############
""",
    script=((UP, UP, RANDOM), (UP, LEFT, RANDOM), (UP, LEFT, RANDOM), (UP, LEFT, RANDOM)) + ((UP, UP, RANDOM),) * 4,
)

STANDING = Scene(
    name="two agents stand behind a box (no push) for four steps, then push it up together",
    text="""
############
#....G.....#
#..........#
#..........#
#....BB....#
#....BB....#
#....AA....#
#..........#
#.........A#
############
""",
    script=((STAY, STAY, RANDOM),) * 4 + ((UP, UP, RANDOM),) * 3,
)

TWO_BOXES = Scene(
    name="two pairs push two neighbouring boxes up; the inner pushers 1 and 2 are neighbours of different boxes",
    text="""
###########
#..G..G...#
#.........#
#.........#
#.........#
#.........#
#.BB.BB...#
#.BB.BB...#
#.AA.AA...#
#.........#
#........A#
###########
""",
    script=((UP, UP, UP, UP, RANDOM),) * 5,
)

SCENES: tuple[Scene, ...] = (PUSH_PAIR, APPROACH, STANDING, TWO_BOXES)
"""Every scene, for the training-separation runs."""


def record_scene(scene: Scene, seed: int = 0) -> tuple[list[EnvState], np.ndarray]:
    """Step a core through the script: the T states before each step and the actions int8 [T, N] taken."""
    layout = scene.layout
    script = np.asarray(scene.script, dtype=np.int64)
    if script.ndim != 2 or script.shape[1] != layout.n_agents:
        raise ConfigError(f"scene {scene.name!r}: script must be [T, {layout.n_agents}], got {script.shape}")
    rng = np.random.default_rng(seed)
    actions = np.where(script == RANDOM, rng.integers(0, NUM_ACTIONS, size=script.shape), script).astype(np.int8)
    core = BoxPushCore(layout, n_envs=1, mode=scene.mode, max_steps=max(1, len(script)), seed=seed)
    states = []
    for t in range(len(actions)):
        states.append(core.snapshot(0))
        core.step(actions[t][None])
    return states, actions


def window_requests(
    states: Sequence[EnvState],
    actions: np.ndarray,
    window: int,
    hidden_size: int,
    worker_id: int = 0,
    env_index: int = 0,
) -> list[ProbeRequest]:
    """One request per step t: the window of up to ``window`` states ending at t (shorter at the episode start),
    with zero affect-GRU states before it (a scripted episode has no policy)."""
    n = actions.shape[1]
    requests = []
    for t in range(len(states)):
        start = max(0, t - window + 1)
        requests.append(ProbeRequest.from_states(
            (worker_id, env_index, t), states[start : t + 1], actions[start : t + 1],
            np.zeros((n, hidden_size), dtype=np.float32),
        ))
    return requests
