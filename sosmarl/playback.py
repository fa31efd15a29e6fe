"""Episodes played outside training and drawn frame by frame: a seeded random or a trained policy, to frames.

``rollout_frames`` plays a policy (:data:`Policy`: looks at the env, returns a :class:`Decision`) on a
PettingZoo env of one copy (``episode_env``) and draws every state with its groups; ``render_checkpoint``
does it for a trained policy on its run's map, one episode from seed 0. Shared by ``render``, ``train --gif``,
the dashboard's episode and the benchmarks; the command line's own parsing stays in ``sosmarl.commands``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from env_server.constants import NUM_ACTIONS
from learner.config import ModelConfig
from sosmarl.policy_files import load_policy

if TYPE_CHECKING:
    from env_server.pz_env import BoxPushParallelEnv
    from env_server.scenarios import Scenario
    from learner.policy import Policy as SosPolicy

DEFAULT_FPS = 5.0
"""GIF frames per second."""


@dataclass(frozen=True)
class Decision:
    """What a policy decides in one state."""

    actions: np.ndarray
    """int [N] joint action, 0..4 per agent."""
    groups: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    """(group_id [N], order [N], sigma [N]) drawn as the overlay of this state's frame; None draws none."""


Policy = Callable[["BoxPushParallelEnv"], Decision]
"""Looks at the env's current state (positions, ``observe_joint()``) and decides; a checkpoint's policy fits here."""


def episode_env(scenario: Scenario, map_seed: int, seed: int, model: ModelConfig | None = None) -> BoxPushParallelEnv:
    """The PettingZoo env of one copy of ``scenario`` on the map of ``map_seed``, drawing RGB frames; with a
    policy's ``model`` config, its agents observe what that policy was trained on (box slots, far boxes)."""
    from env_server.pz_env import BoxPushParallelEnv
    from env_server.scenarios import build_layout

    model = model or ModelConfig()
    return BoxPushParallelEnv(
        build_layout(scenario, map_seed), mode=scenario.mode, max_steps=scenario.max_steps,
        obs_boxes=model.obs_boxes, far_boxes=model.far_boxes, seed=seed, render_mode="rgb_array", name=scenario.name,
    )


def trained_policy(policy: SosPolicy, n_agents: int) -> Policy:
    """Greedy decisions of a trained SOS-MARL policy, with its groups drawn as the overlay."""
    hidden = policy.initial_hidden(1, n_agents)

    def decide(env: BoxPushParallelEnv) -> Decision:
        nonlocal hidden
        grid, box_mask = env.observe_joint()
        out = policy.act(grid[None], box_mask[None].astype(bool), env.agent_positions()[None], hidden,
                         greedy=True, with_values=False)
        hidden = out.hidden
        groups = (out.groups.group_id[0], out.groups.order[0], out.groups.sigma[0])
        return Decision(actions=out.actions[0], groups=groups)

    return decide


def render_checkpoint(path: Path, scenario: Scenario, map_seed: int, out: Path,
                      steps: int | None = None) -> list[np.ndarray]:
    """Render a trained policy on its run's map to ``out`` (GIF or PNG), one episode from seed 0; returns its
    frames (uint8 [H, W, 3])."""
    from env_server.render import save_gif, save_png

    trained = load_policy(path)
    env = episode_env(scenario, map_seed, 0, trained.model_config)
    policy = trained_policy(trained, len(env.possible_agents))
    frames = rollout_frames(env, policy, scenario.max_steps if steps is None else steps, seed=0)
    out.parent.mkdir(parents=True, exist_ok=True)  # a folder inside the run directory may not exist yet
    if out.suffix.lower() == ".gif":
        save_gif(frames, out, fps=DEFAULT_FPS)
    else:
        save_png(frames[-1], out)
    return frames


def random_policy(n_agents: int, seed: int) -> Policy:
    """Uniform random actions from a generator seeded once: the same seed gives the same run."""
    rng = np.random.default_rng(seed)

    def decide(env: BoxPushParallelEnv) -> Decision:
        return Decision(actions=rng.integers(0, NUM_ACTIONS, size=n_agents))

    return decide


def rollout_frames(
    env: BoxPushParallelEnv,
    policy: Policy,
    steps: int,
    *,
    seed: int | None = None,
    cell_size: int | None = None,
) -> list[np.ndarray]:
    """Reset ``env`` (with ``seed``), act ``policy`` for up to ``steps`` steps, and draw every state.

    Returns steps_taken + 1 RGB frames (fewer steps when the episode ends
    first). A state's frame shows the groups of the decision taken in it, and
    a caption line (step, delivered boxes, return) that also keeps
    consecutive GIF frames distinct.
    """
    from env_server.pz_env import check_joint_actions

    env.begin_episode(seed)
    n = len(env.possible_agents)
    frames: list[np.ndarray] = []
    total = 0.0
    done = False
    for t in range(steps + 1):
        decision = None if done or t == steps else policy(env)
        frames.append(_frame(env, t, total, decision, cell_size))
        if decision is None:
            break
        reward, terminated, truncated, _ = env.step_joint(check_joint_actions(decision.actions, n))
        total += reward
        done = terminated or truncated
    return frames


def _frame(env: BoxPushParallelEnv, t: int, total: float, decision: Decision | None, cell_size: int | None) -> np.ndarray:
    from env_server.render import render_state

    delivered = env.boxes_delivered()
    caption = f"{env.name}  step {t}/{env.max_steps}  delivered {int(delivered.sum())}/{len(delivered)}  return {total:+.1f}"
    return render_state(
        env.layout,
        env.agent_positions(),
        env.box_positions(),
        delivered,
        None if decision is None else decision.groups,
        cell_size=cell_size,
        caption=caption,
    )
