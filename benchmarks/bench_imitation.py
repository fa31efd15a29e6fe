"""Can the SOS actor represent a close-cooperation pusher? Behaviour cloning of a scripted one.

A diagnostic for docs/LEARNING.md: if the actor (CNN + GAT observation encoder, group transformer,
sequential decoder) learns to imitate a scripted, partner-blind pusher
(``bench_env.scripted_actions``: walk to the nearer push cell of the nearest box, push) to high accuracy
in a few hundred steps, the observation and the networks are not what keeps RL from learning the task.

    python benchmarks/bench_imitation.py [--scenario close-1b2a-10] [--steps 600] [--envs 64]

Prints the scripted pusher's own success rate, then the cross-entropy and action accuracy every 50 steps
(each step: 8 rollout steps of ``--envs`` copies, half of them moved by random actions for coverage), over the
expert actions the actor can take (moves into walls are masked out of it).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_env import scripted_actions  # noqa: E402

from actors.run_config import load_run_config  # noqa: E402
from env_server.core import BoxPushCore  # noqa: E402
from env_server.scenarios import build_layout, get_scenario  # noqa: E402
from learner.grouping import GroupAssignment, build_group_index  # noqa: E402
from learner.policy import Policy  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="close-1b2a-10")
    parser.add_argument("--steps", type=int, default=600, help="gradient steps")
    parser.add_argument("--envs", type=int, default=64, help="environment copies")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    recipe = ROOT / "configs" / f"{args.scenario}.yaml"
    config = load_run_config(recipe if recipe.is_file() else None, [f"scenario={args.scenario}"])
    scenario = get_scenario(args.scenario)
    core = BoxPushCore(build_layout(scenario, config.map_seed), n_envs=args.envs, mode=scenario.mode,
                       max_steps=scenario.max_steps, obs_boxes=config.model.obs_boxes, seed=args.seed + 5,
                       auto_reset=True, far_boxes=config.model.far_boxes)
    rng = np.random.default_rng(args.seed)
    n = core.n_agents

    def expert() -> tuple[object, np.ndarray]:
        obs = core.observe()
        out = np.zeros((args.envs, n), np.int8)
        scripted_actions(obs.grid, obs.box_mask, np.ones((args.envs, n)),
                         rng.integers(0, 5, (args.envs, n)).astype(np.int8), out)
        return obs, out.astype(np.int64)

    finished: list[bool] = []
    for _ in range(40 * scenario.max_steps):
        _, actions = expert()
        result = core.step(actions)
        finished += list(result.success[result.terminated | result.truncated])
    print(f"scripted pusher on {args.scenario}: success {np.mean(finished):.2f} over {len(finished)} episodes")

    policy = Policy(config.model, config.grouping, seed=args.seed)
    optimizer = torch.optim.Adam(policy.parameters(), lr=config.learner.lr)
    start = time.perf_counter()
    for step in range(args.steps + 1):
        grids, masks, targets = [], [], []
        for _ in range(8):
            obs, actions = expert()
            grids.append(obs.grid.copy())
            masks.append(obs.box_mask.copy())
            targets.append(actions)
            core.step(actions if rng.random() < 0.5 else rng.integers(0, 5, (args.envs, n)))
        grid = np.concatenate(grids)  # [R, N, C, 11, 11]
        rows = len(grid)
        groups = build_group_index(GroupAssignment(np.zeros((rows, n), np.int64), np.tile(np.arange(n), (rows, 1)),
                                                   np.zeros((rows, n), np.float32)))  # one group per state
        index, member = torch.from_numpy(groups.index), torch.from_numpy(groups.mask)
        taken = torch.from_numpy(np.concatenate(targets).reshape(-1))[index].masked_fill(~member, 0)
        evaluation = policy.evaluate(torch.from_numpy(grid.reshape(rows * n, *grid.shape[2:])),
                                     torch.from_numpy(np.concatenate(masks).reshape(rows * n, -1)), index, member, taken)
        # The scripted pusher's random actions may walk into walls, which the actor masks (model.mask_wall_moves):
        # those targets cannot be imitated and are left out.
        valid = member.clone()
        if evaluation.allowed is not None:
            valid &= evaluation.allowed.gather(-1, taken[..., None])[..., 0]
        loss = torch.nn.functional.cross_entropy(evaluation.logits[valid], taken[valid])
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if step % 50 == 0:
            accuracy = (evaluation.logits[valid].argmax(-1) == taken[valid]).float().mean()
            print(f"step {step:4d}  cross-entropy {loss.item():.3f}  accuracy {accuracy.item():.3f}  "
                  f"{time.perf_counter() - start:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
