"""How a policy does on the start curriculum's levels: per box, by the pushes it still needs and its pushers' walk.

A diagnostic for docs/LEARNING.md. A run's curriculum can stall at a level for hundreds of updates; this plays
``--starts`` curriculum starts of level ``--level`` (the training-side placement, ``actors.curriculum``) with a
checkpoint, greedy and sampled, and prints the episodes won, the boxes delivered, and the delivered share of the
boxes by their pushes to go (1..R + 1) and the summed Manhattan distance of the nearest agents to their two push
cells. Without ``--checkpoint`` it asks the placement itself a question instead: in how many level-0 starts does
every pair pushing at once, in each box's best direction, win the episode in one step.

    python benchmarks/curriculum_check.py --scenario close-2b4a-14 --level 1 --checkpoint RUN_OR_FILE [--horizon 8]
    python benchmarks/curriculum_check.py --scenario close-2b4a-14   # the level-0 starts' one-push check
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from actors.curriculum import ExplorationConfig, StartCurriculum  # noqa: E402
from actors.evaluation import play_episodes  # noqa: E402
from actors.shaping import push_cells  # noqa: E402
from env_server.core import BoxPushCore  # noqa: E402
from env_server.scenarios import build_layout, get_scenario  # noqa: E402


def curriculum_starts(scenario_name: str, map_seed: int, level: int, starts: int, horizon: int, obs_boxes: int,
                      seed: int, far_boxes: bool = False) -> BoxPushCore:
    """A core of ``starts`` copies, each at a curriculum start of ``level`` (``horizon``: its step limit, 0 = T)."""
    scenario = get_scenario(scenario_name)
    core = BoxPushCore(build_layout(scenario, map_seed), n_envs=starts, mode=scenario.mode,
                       max_steps=scenario.max_steps, obs_boxes=obs_boxes, seed=seed, auto_reset=False,
                       far_boxes=far_boxes)
    config = ExplorationConfig(scenario_fraction=0.0, start_radius=level, curriculum_horizon=horizon)
    StartCurriculum(config, core, seed=seed).restart(np.arange(starts))
    return core


def push_plan(core: BoxPushCore) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per copy and box: the pushes to go int [E, M], the summed distance of the nearest agents to the two push
    cells int [E, M], and each agent's action pushing its box in the best direction (0 off the push cells)."""
    state, best = core.state(), core.best_push_dir
    n_envs, n_boxes = state.box_pos.shape[:2]
    pushes = core.potential[state.box_pos[..., 0], state.box_pos[..., 1]]
    walk = np.zeros((n_envs, n_boxes), np.int64)
    actions = np.zeros(state.agent_pos.shape[:2], np.int64)
    for e in range(n_envs):
        for b, (r, c) in enumerate(state.box_pos[e]):
            k = int(best[r, c])
            if state.delivered[e, b] or k < 0:
                continue
            r1, c1, r2, c2 = push_cells(int(r), int(c), k)
            cells = np.array([(r1, c1), (r2, c2)])
            walk[e, b] = np.abs(state.agent_pos[e][:, None, :] - cells[None]).sum(-1).min(0).sum()
            on = (state.agent_pos[e][:, None, :] == cells[None]).all(-1).any(1)  # [N]
            actions[e, on] = k + 1
    return pushes, walk, actions


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="close-2b4a-14")
    parser.add_argument("--map-seed", type=int, default=0)
    parser.add_argument("--level", type=int, default=0, help="the curriculum level R")
    parser.add_argument("--starts", type=int, default=800)
    parser.add_argument("--horizon", type=int, default=0, help="explore.curriculum_horizon of the starts (0: T)")
    parser.add_argument("--checkpoint", type=Path, help="a policy file, run directory or checkpoint")
    parser.add_argument("--seed", type=int, default=5)
    args = parser.parse_args(argv)
    if args.level < 0 or args.starts < 1:
        parser.error("--level must be >= 0 and --starts >= 1")
    if args.checkpoint is None:
        core = curriculum_starts(args.scenario, args.map_seed, 0, args.starts, 0, 3, args.seed)
        _, _, actions = push_plan(core)
        won = core.step(actions).success
        print(f"{args.scenario}: {won.mean():.3f} of {args.starts} level-0 starts won by every pair pushing at once")
        return 0
    from sosmarl.policy_files import load_policy

    policy = load_policy(args.checkpoint)
    for greedy in (True, False):
        core = curriculum_starts(args.scenario, args.map_seed, args.level, args.starts, args.horizon,
                                 policy.model_config.obs_boxes, args.seed, policy.model_config.far_boxes)
        pushes, walk, _ = push_plan(core)
        played = play_episodes(core, policy, greedy)
        delivered = core.state().delivered
        print(f"level {args.level} {'greedy' if greedy else 'sampled'}: episodes won {played.success.mean():.3f}, "
              f"boxes delivered {delivered.mean():.3f}")
        for p in range(1, args.level + 2):
            for d in range(0, 3):
                chosen = (pushes == p) & (walk == d)
                if chosen.sum() >= 20:
                    print(f"  {p} push(es) to go, pushers {d} step(s) off: {delivered[chosen].mean():.2f} "
                          f"of {int(chosen.sum())} boxes")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
