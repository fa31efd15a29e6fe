"""The standard PettingZoo -> SuperSuit -> Stable-Baselines3 path on the box-pushing world.

Every agent becomes one slot of a vector env (parameter sharing: one PPO policy acts for all of them),
trained by Stable-Baselines3's PPO; at the end of every episode the step's infos carry its outcome
(``success``, ``reach_rate``, ``steps``), which SuperSuit's vector env keeps because the world's reset infos
hold none of those keys (docs/ENVIRONMENT.md, "PettingZoo").

    pip install -e ".[sb3]"          # supersuit, stable-baselines3 (the set-up command installs them)
    .venv/bin/python examples/sb3_ppo.py --scenario arena-1b2a-10 --steps 20000

This is independent learners on flattened observations, not SOS-MARL: a baseline from the ecosystem,
and a check that the world plugs into it.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
import supersuit as ss
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.utils import set_random_seed

from env_server import make_env


class Outcomes(BaseCallback):
    """Collects the outcome of every finished episode from the vector env's step infos.

    The vector env has one slot per agent, copy-major (copy 0's agents, then copy 1's, ...); every agent of
    a copy ends its episode at once with the same outcome, so the first agent's slot speaks for the copy.
    """

    def __init__(self, n_agents: int) -> None:
        super().__init__()
        self.n_agents = n_agents
        self.success: list[bool] = []
        self.reach: list[float] = []

    def _on_step(self) -> bool:
        dones: np.ndarray = self.locals["dones"]  # [copies * agents]
        infos: list[dict[str, Any]] = self.locals["infos"]
        for slot in range(0, len(dones), self.n_agents):
            if dones[slot]:
                self.success.append(bool(infos[slot]["success"]))
                self.reach.append(float(infos[slot]["reach_rate"]))
        return True


def _flat(obs: dict[str, np.ndarray], space: Any) -> np.ndarray:
    return np.concatenate([obs["grid"].ravel(), obs["box_mask"].ravel()]).astype(np.float32)


def _flat_space(space: spaces.Dict) -> spaces.Box:
    size = sum(int(np.prod(sub.shape)) for sub in space.values())
    return spaces.Box(0.0, 1.0, (size,), np.float32)


def vector_env(env: Any, copies: int) -> Any:
    """``copies`` copies of a PettingZoo env of the world, one vector-env slot per agent, for Stable-Baselines3."""
    # the observation is a Dict (grid uint8 [C, 11, 11], box_mask [K]): one float vector for an MLP policy
    env = ss.observation_lambda_v0(env, _flat, _flat_space)
    env = ss.pettingzoo_env_to_vec_env_v1(env)
    return ss.concat_vec_envs_v1(env, copies, num_cpus=0, base_class="stable_baselines3")


def train(scenario: str, steps: int, copies: int = 4, seed: int = 0, n_steps: int = 64) -> Outcomes:
    """PPO with shared parameters for ``steps`` agent-steps; returns the finished episodes' outcomes."""
    torch.set_num_threads(1)  # an MLP this small runs fastest on one thread, and a busy machine hurts two more
    venv = vector_env(make_env(scenario, seed=seed), copies)
    set_random_seed(seed)  # not PPO(seed=...): that calls VecEnv.seed, which SuperSuit's vector env lacks
    model = PPO("MlpPolicy", venv, n_steps=n_steps, batch_size=64, verbose=0, device="cpu")
    outcomes = Outcomes(venv.num_envs // copies)
    model.learn(total_timesteps=steps, callback=outcomes)
    venv.close()
    return outcomes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="arena-1b2a-10")
    parser.add_argument("--steps", type=int, default=20_000, help="agent-steps to train")
    parser.add_argument("--copies", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    outcomes = train(args.scenario, args.steps, args.copies, args.seed)
    last = outcomes.success[-100:]
    print(f"{len(outcomes.success)} episodes ({args.copies} copies); success over the last {len(last)}: "
          f"{np.mean(last) if last else float('nan'):.0%}; mean reach rate {np.mean(outcomes.reach[-100:] or [np.nan]):.2f}")


if __name__ == "__main__":
    main()
