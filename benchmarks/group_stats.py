"""How often a trained SOS-MARL policy groups its agents, and whether it does where close pushes happen.

    python benchmarks/group_stats.py --checkpoint RUN_DIR --scenario close-1b2a-10 [--episodes 50] [--sample]
        [--set KEY=VALUE ...]

Plays ``--episodes`` episodes from the evaluation seeds (greedy unless ``--sample``) and counts, per step:

- ``grouped``: the share of agent-steps spent in a group of two or more;
- ``together``: the share of steps in which some pair of agents touches the same undelivered box (each
  side-adjacent to its 2x2 block): the states in which a close push is possible;
- ``grouped_when_together``: of those touching pairs, the share in the same group (the decision over them is
  sequential, the second conditioned on the first);
- the success rate of the episodes played.

Prints one JSON object. docs/RESULTS.md, "close-1b2a-10", uses it to say why auto grouping lags there.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def touching(agent_pos: np.ndarray, box_pos: np.ndarray, delivered: np.ndarray) -> np.ndarray:
    """bool [N, M]: agent i is side-adjacent to (outside, next to an edge cell of) box m's 2x2 block.

    agent_pos int [N, 2] (row, col); box_pos int [M, 2] anchors (top-left cells); delivered bool [M].
    """
    dr = agent_pos[:, None, 0] - box_pos[None, :, 0]  # [N, M] row offset from the anchor
    dc = agent_pos[:, None, 1] - box_pos[None, :, 1]
    above_below = ((dr == -1) | (dr == 2)) & ((dc == 0) | (dc == 1))
    left_right = ((dc == -1) | (dc == 2)) & ((dr == 0) | (dr == 1))
    return (above_below | left_right) & ~delivered[None, :]


def main(argv: list[str] | None = None) -> int:
    from actors.eval_seed import EVAL_SEED
    from env_server.scenarios import apply_overrides, get_scenario
    from sosmarl.commands.eval_cmd import trained_map_seed
    from sosmarl.commands.render_cmd import _env, load_policy

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, required=True, help="a run directory or a policy file")
    parser.add_argument("--scenario", required=True)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--sample", action="store_true", help="sample actions instead of greedy play")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scenario override")
    args = parser.parse_args(argv)

    scenario = apply_overrides(get_scenario(args.scenario), args.set)
    policy = load_policy(args.checkpoint)
    env = _env(scenario, trained_map_seed(args.checkpoint), EVAL_SEED)
    n = len(env.possible_agents)
    agent_steps = grouped = steps = together_steps = pairs = pairs_grouped = successes = 0
    for episode in range(args.episodes):
        env.begin_episode(seed=EVAL_SEED + episode)
        hidden = policy.initial_hidden(1, n)
        done = False
        while not done:
            grid, box_mask = env.observe_joint()
            positions = env.agent_positions()
            out = policy.act(grid[None], box_mask[None].astype(bool), positions[None], hidden,
                             greedy=not args.sample, with_values=False)
            hidden = out.hidden
            group_id = np.asarray(out.groups.group_id[0])  # [N]
            sizes = np.bincount(group_id, minlength=n)[group_id]  # [N] size of each agent's group
            agent_steps += n
            grouped += int((sizes >= 2).sum())
            touch = touching(positions, env.box_positions(), env.boxes_delivered())  # [N, M]
            shared = touch.astype(np.int64) @ touch.T.astype(np.int64)  # [N, N] boxes both touch
            i, j = np.nonzero(np.triu(shared > 0, k=1))
            steps += 1
            together_steps += int(len(i) > 0)
            pairs += len(i)
            pairs_grouped += int((group_id[i] == group_id[j]).sum())
            _, terminated, truncated, info = env.step_joint(np.asarray(out.actions[0]))
            done = terminated or truncated
        successes += int(info["success"])
    print(json.dumps({
        "checkpoint": str(args.checkpoint), "scenario": scenario.name, "episodes": args.episodes,
        "greedy": not args.sample, "success_rate": successes / args.episodes,
        "grouped": grouped / agent_steps, "together": together_steps / steps,
        "grouped_when_together": pairs_grouped / pairs if pairs else None, "touching_pairs": pairs,
    }))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
