"""The critic against the truth, cell by cell: where a one-box room's value head is right, and what the team does.

A diagnostic for docs/LEARNING.md (issue 22). A box and one agent stay fixed; the other agent stands on each free
cell in turn. For every such state it prints three maps of the room:

- ``V``: the value head's estimate (the mean of the two agents' V(o_g)_m, the baseline of the return-based
  advantage; it is trained to the shaped return, which exceeds the env's return by 0.1 x the start's walk);
- ``MC``: the truth under the same policy, the mean discounted env return of ``--copies`` sampled episodes
  started there (the evaluation seeds of ``sosmarl eval``);
- ``pi``: the leader's (agent 0's) most likely first action (``.`` stay, ``^ v < >``) and its probability.

A critic that agrees with MC where the policy fails says the failure is the policy's (an action never tried);
one that disagrees says the critic is wrong there.

    python benchmarks/critic_map.py --checkpoint RUN_DIR --box 3,3 --fixed 5,4 [--moving 0] [--copies 100]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from actors.eval_seed import EVAL_SEED  # noqa: E402
from actors.evaluation import play_episodes  # noqa: E402
from env_server.core import BoxPushCore  # noqa: E402
from env_server.scenarios import build_layout, get_scenario  # noqa: E402
from env_server.state import EnvState  # noqa: E402
from sosmarl.policy_files import load_policy  # noqa: E402

ARROWS = ".^v<>"
"""One character per action index (stay, up, down, left, right: ``env_server.constants.ACTION_DELTAS``)."""


def cell(text: str) -> tuple[int, int]:
    """'ROW,COL' -> (row, col)."""
    try:
        row, col = (int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not ROW,COL") from None
    return row, col


def starts(walls: np.ndarray, box: tuple[int, int], fixed: tuple[int, int]) -> list[tuple[int, int]]:
    """The free cells [(row, col)] the moving agent can stand on: floor, not under the box, not the fixed agent's."""
    under_box = np.zeros_like(walls)
    under_box[box[0] : box[0] + 2, box[1] : box[1] + 2] = True
    return [(int(r), int(c)) for r, c in np.argwhere(~walls & ~under_box) if (r, c) != fixed]


def measure(policy, scenario_name: str, map_seed: int, box: tuple[int, int], fixed: tuple[int, int], moving: int,
            copies: int, gamma: float) -> dict[str, np.ndarray]:
    """float [H, W] maps ``value``, ``mc_return``, ``success``, ``leader_prob`` and int ``leader_action``
    (nan / -1 off the free cells) for the states described in the module docstring."""
    scenario = get_scenario(scenario_name)
    layout = build_layout(scenario, map_seed)
    if layout.n_boxes != 1 or layout.n_agents != 2:
        raise SystemExit(f"error: critic_map takes one box and two agents; {scenario_name} has "
                         f"{layout.n_boxes} and {layout.n_agents}")
    cells = starts(layout.walls, box, fixed)
    if layout.walls[fixed] or fixed not in starts(layout.walls, box, (-1, -1)):
        raise SystemExit(f"error: the fixed agent's cell {fixed} is a wall or under the box")
    n = len(cells) * copies
    core = BoxPushCore(layout, n_envs=n, mode=scenario.mode, max_steps=scenario.max_steps,
                       obs_boxes=policy.model_config.obs_boxes, seed=EVAL_SEED, auto_reset=False,
                       far_boxes=policy.model_config.far_boxes)
    for e in range(n):
        agents = [cells[e // copies], fixed] if moving == 0 else [fixed, cells[e // copies]]
        core.restore(e, EnvState(np.array(agents, np.int16), np.array([box], np.int16), np.zeros(1, bool),
                                 np.zeros(2, np.int8), 0))
    # The first state of each start, once: the value head and the leader's distribution.
    first = core.observe()
    grid = torch.as_tensor(first.grid[::copies]).flatten(0, 1)  # [S * 2, C, 11, 11]
    box_mask = torch.as_tensor(first.box_mask[::copies]).flatten(0, 1)  # [S * 2, x]
    index = torch.arange(2 * len(cells)).reshape(-1, 2)  # [S, 2]: one group, agent 0 leads (index order)
    with torch.no_grad():
        ev = policy.evaluate(grid, box_mask, index, torch.ones_like(index, dtype=torch.bool),
                             torch.zeros_like(index))
        leader = torch.softmax(ev.logits[:, 0].float(), dim=-1)  # [S, A]
    # Sampled episodes from every start: the discounted env return and the success.
    played = play_episodes(core, policy, greedy=False, gamma=gamma)
    success, ret = played.success, played.discounted
    shape = layout.walls.shape
    maps = {key: np.full(shape, np.nan) for key in ("value", "mc_return", "success", "leader_prob")}
    maps["leader_action"] = np.full(shape, -1)
    for s, (r, c) in enumerate(cells):
        maps["value"][r, c] = ev.value[s].float().mean().item()
        maps["mc_return"][r, c] = ret[s * copies : (s + 1) * copies].mean()
        maps["success"][r, c] = success[s * copies : (s + 1) * copies].mean()
        maps["leader_prob"][r, c] = leader[s].max().item()
        maps["leader_action"][r, c] = int(leader[s].argmax())
    return maps


def draw(values: np.ndarray, walls: np.ndarray, box: tuple[int, int], fixed: tuple[int, int], fmt) -> str:
    """One map as text: ``##`` walls, ``BX`` the box, ``FX`` the fixed agent, ``fmt(r, c)`` elsewhere."""
    lines = []
    for r in range(walls.shape[0]):
        row = []
        for c in range(walls.shape[1]):
            if walls[r, c]:
                row.append("   ##")
            elif box[0] <= r <= box[0] + 1 and box[1] <= c <= box[1] + 1:
                row.append("   BX")
            elif (r, c) == fixed:
                row.append("   FX")
            else:
                row.append(fmt(r, c))
        lines.append(" ".join(row))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, required=True,
                        help="a policy .safetensors file, a run directory or a learner checkpoint ckpt_*.pt")
    parser.add_argument("--scenario", default="close-1b2a-10")
    parser.add_argument("--map-seed", type=int, default=0)
    parser.add_argument("--box", type=cell, required=True, help="the box's anchor (top-left cell), ROW,COL")
    parser.add_argument("--fixed", type=cell, required=True, help="the cell of the agent that stays, ROW,COL")
    parser.add_argument("--moving", type=int, choices=(0, 1), default=0, help="which agent visits every cell")
    parser.add_argument("--copies", type=int, default=100, help="sampled episodes per start")
    parser.add_argument("--gamma", type=float, default=0.99, help="discount of the Monte-Carlo return")
    args = parser.parse_args(argv)
    if not args.checkpoint.exists():
        print(f"error: no policy at {args.checkpoint}", file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    policy = load_policy(args.checkpoint)
    policy.eval()
    maps = measure(policy, args.scenario, args.map_seed, args.box, args.fixed, args.moving, args.copies, args.gamma)
    walls = build_layout(get_scenario(args.scenario), args.map_seed).walls
    print(f"{args.checkpoint} on {args.scenario}: box at {args.box}, agent {1 - args.moving} fixed at {args.fixed}, "
          f"agent {args.moving} on each cell")
    print("V, the value head:")
    print(draw(maps["value"], walls, args.box, args.fixed, lambda r, c: f"{maps['value'][r, c]:5.1f}"))
    print(f"MC, the discounted env return of {args.copies} sampled episodes (gamma {args.gamma}):")
    print(draw(maps["mc_return"], walls, args.box, args.fixed, lambda r, c: f"{maps['mc_return'][r, c]:5.1f}"))
    print("pi, the leader's most likely first action and its probability:")
    print(draw(maps["leader_prob"], walls, args.box, args.fixed,
               lambda r, c: f"{ARROWS[maps['leader_action'][r, c]]}{maps['leader_prob'][r, c]:4.2f}"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
