"""How often a trained SOS-MARL policy groups its agents, and whether it does where close pushes happen.

    python benchmarks/group_stats.py --checkpoint RUN_DIR --scenario close-1b2a-10 [--episodes 50] [--sample]
        [--set KEY=VALUE ...]

Plays ``--episodes`` episodes from the evaluation seeds (greedy unless ``--sample``) and counts, per step:

- ``grouped``: the share of agent-steps spent in a group of two or more;
- ``together``: the share of steps in which some pair of agents stands on the same side of the same
  undelivered box (both side-adjacent to that edge of its 2x2 block): the states in which the pair can push it
  together, where the probes label the pair coupled;
- ``grouped_when_together``: of those pairs, the share in the same group (the decision over them is
  sequential, the second conditioned on the first);
- ``touching`` / ``grouped_when_touching``: the same for pairs touching the same box from any sides;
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
    """int8 [N, M]: the side of box m's 2x2 block that agent i is next to (outside, next to an edge cell):
    1 above, 2 below, 3 left, 4 right; 0 when not next to it or the box is delivered.

    agent_pos int [N, 2] (row, col); box_pos int [M, 2] anchors (top-left cells); delivered bool [M].
    """
    dr = agent_pos[:, None, 0] - box_pos[None, :, 0]  # [N, M] row offset from the anchor
    dc = agent_pos[:, None, 1] - box_pos[None, :, 1]
    in_cols, in_rows = (dc == 0) | (dc == 1), (dr == 0) | (dr == 1)
    side = np.select([(dr == -1) & in_cols, (dr == 2) & in_cols, (dc == -1) & in_rows, (dc == 2) & in_rows],
                     [1, 2, 3, 4], 0).astype(np.int8)
    return np.where(delivered[None, :], np.int8(0), side)


def pairs_at_boxes(side: np.ndarray, same_side: bool) -> tuple[np.ndarray, np.ndarray]:
    """(i, j) with i < j of the agent pairs next to a common box (on the same side of it when ``same_side``);
    ``side`` int [N, M] from :func:`touching`."""
    if same_side:
        shared = ((side[:, None, :] == side[None, :, :]) & (side[:, None, :] > 0)).any(-1)  # [N, N]
    else:
        touch = (side > 0).astype(np.int64)
        shared = touch @ touch.T > 0
    i, j = np.nonzero(np.triu(shared, k=1))
    return i, j


def main(argv: list[str] | None = None) -> int:
    from actors.eval_seed import EVAL_SEED
    from env_server.scenarios import apply_overrides, get_scenario
    from sosmarl.playback import episode_env
    from sosmarl.policy_files import load_policy, trained_map_seed

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, required=True, help="a run directory or a policy file")
    parser.add_argument("--scenario", required=True)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--sample", action="store_true", help="sample actions instead of greedy play")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scenario override")
    args = parser.parse_args(argv)

    scenario = apply_overrides(get_scenario(args.scenario), args.set)
    policy = load_policy(args.checkpoint)
    env = episode_env(scenario, trained_map_seed(args.checkpoint), EVAL_SEED)
    n = len(env.possible_agents)
    agent_steps = grouped = steps = successes = 0
    counts = {key: [0, 0, 0] for key in ("together", "touching")}  # steps with a pair, pairs, pairs grouped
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
            side = touching(positions, env.box_positions(), env.boxes_delivered())  # [N, M]
            steps += 1
            for key, same_side in (("together", True), ("touching", False)):
                i, j = pairs_at_boxes(side, same_side)
                counts[key][0] += int(len(i) > 0)
                counts[key][1] += len(i)
                counts[key][2] += int((group_id[i] == group_id[j]).sum())
            _, terminated, truncated, info = env.step_joint(np.asarray(out.actions[0]))
            done = terminated or truncated
        successes += int(info["success"])
    print(json.dumps({
        "checkpoint": str(args.checkpoint), "scenario": scenario.name, "episodes": args.episodes,
        "greedy": not args.sample, "success_rate": successes / args.episodes,
        "grouped": grouped / agent_steps,
        **{k: v for key, (with_pair, pairs, pairs_grouped) in counts.items() for k, v in (
            (key, with_pair / steps), (f"{key}_pairs", pairs),
            (f"grouped_when_{key}", pairs_grouped / pairs if pairs else None))},
    }))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
