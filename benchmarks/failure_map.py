"""Where a policy fails: greedy episodes of a scenario's own starts, broken down by each box's start anchor.

A diagnostic for docs/LEARNING.md. A success rate says how often a policy fails, not where; in a small room
the failures of a memoryless policy cluster on a few start anchors (a push direction never learned), and
that decides the fix (more starts there, not more steps). For every box it prints a map of
``failed/started`` per start anchor (anchor = the box's top-left cell), then how the failed episodes end:
the box never moved, the agents frozen for the episode's last 10 steps, or still moving, in how many the
last joint move sends two agents into one cell (or swaps them), which the world refuses to both, and in how many
a state repeats within the last 40 steps (a greedy policy of the state alone then loops until the end), the
periods of those cycles, and how sure the policy is of its greedy moves there (the mean probability its sampling
distribution gives them, against the same in the episodes it wins): a cycle the policy is unsure of is a
tie that sampling breaks; a sure one is a habit that sampling repeats too.

    python benchmarks/failure_map.py --checkpoint policies/close-1b2a-10.safetensors [--episodes 500] [--json F]
    python benchmarks/failure_map.py --checkpoint P --pushers-in-place [--sample]

Episodes use the evaluation seeds (``actors.eval_seed.EVAL_SEED``), as ``sosmarl eval`` does.
``--pushers-in-place`` (one-box scenarios) asks another question: from every anchor, with the two agents
already on the cells behind the box for its best push (in both orders), how often is the box delivered
within the episode? A start the team fails there fails on the push sequence itself (e.g. a push that
changes direction, after which the pair must walk around the box), not on the approach.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from actors.eval_seed import EVAL_SEED  # noqa: E402
from actors.evaluation import play_episodes  # noqa: E402
from env_server.core import BoxPushCore  # noqa: E402
from env_server.scenarios import build_layout, get_scenario  # noqa: E402
from learner.networks.action_mask import collision_free  # noqa: E402
from sosmarl.policy_files import load_policy  # noqa: E402  (a policy file, a run directory or a checkpoint)

FROZEN_STEPS = 10
"""A failed episode whose agents did not move in its last FROZEN_STEPS steps counts as frozen."""
CYCLE_STEPS = 40
"""A failed episode that is in one state twice (agents, boxes) within its last CYCLE_STEPS steps counts as
cycling: a greedy policy that reads only the state then repeats the loop until the episode's end."""


def play(checkpoint: Path, scenario_name: str, map_seed: int, episodes: int, greedy: bool) -> dict[str, np.ndarray]:
    """Play the episodes; per-episode records (box start anchors, delivered flags, lengths, box moves, frozen)."""
    policy = load_policy(checkpoint)
    policy.eval()
    scenario = get_scenario(scenario_name)
    layout = build_layout(scenario, map_seed)
    core = BoxPushCore(layout, n_envs=episodes, mode=scenario.mode, max_steps=scenario.max_steps,
                       obs_boxes=policy.model_config.obs_boxes, seed=EVAL_SEED, auto_reset=False,
                       far_boxes=policy.model_config.far_boxes)
    start = core.state()
    box0 = start.box_pos.copy()  # [E, M, 2]
    hidden = policy.initial_hidden(episodes, layout.n_agents)
    done = np.zeros(episodes, bool)
    delivered = np.zeros((episodes, layout.n_boxes), bool)
    length = np.zeros(episodes, np.int32)
    moves = np.zeros(episodes, np.int32)
    last_pos = np.zeros((episodes, layout.n_agents, 2), np.int64)  # each episode's last joint move: from where
    last_act = np.zeros((episodes, layout.n_agents), np.int64)  # and which actions
    positions: list[np.ndarray] = []  # [T] of [E, N, 2]
    confidence: list[np.ndarray] = []  # [T] of [E, N]: pi(a_t | ...) of each agent's chosen action
    box_path: list[np.ndarray] = []  # [T] of [E, M, 2], delivered boxes at (-1, -1)
    with torch.no_grad():
        while not done.all():
            obs, state = core.observe(), core.state()
            out = policy.act(obs.grid, obs.box_mask, state.agent_pos, hidden, greedy=greedy, with_values=False)
            positions.append(state.agent_pos.copy())
            confidence.append(np.exp(out.log_prob))
            box_path.append(np.where(state.delivered[..., None], -1, state.box_pos))
            result = core.step(out.actions)
            hidden = out.hidden
            after = core.state()
            live = ~done
            moves[live] += (after.box_pos[live] != state.box_pos[live]).any(axis=(1, 2))
            ended = live & (result.terminated | result.truncated)
            last_pos[live], last_act[live] = state.agent_pos[live], out.actions[live]
            delivered[ended] = after.delivered[ended]
            length[ended] = result.steps[ended]
            done |= ended
    path = np.stack(positions)  # [T, E, N, 2]
    frozen = np.array([
        length[e] >= FROZEN_STEPS and bool((path[length[e] - FROZEN_STEPS : length[e], e] == path[length[e] - 1, e]).all())
        for e in range(episodes)
    ])
    boxes = np.stack(box_path)  # [T, E, M, 2]
    period = np.array([_cycle_period(path[max(length[e] - CYCLE_STEPS, 0) : length[e], e],
                                     boxes[max(length[e] - CYCLE_STEPS, 0) : length[e], e]) for e in range(episodes)])
    sure = np.stack(confidence)  # [T, E, N]
    tail = np.array([sure[max(length[e] - CYCLE_STEPS, 0) : length[e], e].mean() for e in range(episodes)])
    whole = np.array([sure[: length[e], e].mean() for e in range(episodes)])
    # A last joint move in which two agents enter one cell or swap: the world stops both (ENVIRONMENT.md, rule 5).
    free = collision_free(torch.from_numpy(last_pos), torch.from_numpy(last_act),
                          torch.ones(last_act.shape, dtype=torch.bool))  # [E, N, A], every agent after the others
    chosen_free = free.gather(-1, torch.from_numpy(last_act)[..., None])[..., 0]  # [E, N]
    collided = (~chosen_free).any(dim=1).numpy()
    return {"box0": box0, "delivered": delivered, "length": length, "moves": moves, "frozen": frozen,
            "collided": collided, "cycled": period > 0, "period": period, "tail_confidence": tail,
            "confidence": whole}


def _cycle_period(agents: np.ndarray, boxes: np.ndarray) -> int:
    """The steps between the first repeat of a state in a stretch of one episode (agents int [T, N, 2], boxes
    int [T, M, 2]) and its first visit; 0 when no state repeats."""
    seen: dict[bytes, int] = {}
    for t in range(len(agents)):
        key = agents[t].tobytes() + boxes[t].tobytes()
        if key in seen:
            return t - seen[key]
        seen[key] = t
    return 0


def from_pushers_in_place(checkpoint: Path, scenario_name: str, map_seed: int, copies: int,
                          greedy: bool) -> np.ndarray:
    """float [H, W]: per anchor with a valid push, the delivered fraction of ``copies`` episodes started with
    the box there and the agents on its push cells (nan elsewhere); one-box, two-agent scenarios."""
    from actors.shaping import push_cells
    from env_server.state import EnvState

    policy = load_policy(checkpoint)
    policy.eval()
    scenario = get_scenario(scenario_name)
    layout = build_layout(scenario, map_seed)
    if layout.n_boxes != 1 or layout.n_agents != 2:
        raise SystemExit(f"error: --pushers-in-place takes one box and two agents; {scenario_name} has "
                         f"{layout.n_boxes} and {layout.n_agents}")
    best_dir = BoxPushCore(layout, n_envs=1, mode=scenario.mode).best_push_dir
    starts = []  # (anchor, agent cells) of every anchor whose two push cells are floor
    for r, c in np.argwhere(best_dir >= 0):
        r1, c1, r2, c2 = push_cells(int(r), int(c), int(best_dir[r, c]))
        if not (layout.walls[r1, c1] or layout.walls[r2, c2]):
            starts.append(((int(r), int(c)), [(r1, c1), (r2, c2)]))
    # All anchors' copies in one batch: [anchors * copies] episodes, stepped together.
    core = BoxPushCore(layout, n_envs=len(starts) * copies, mode=scenario.mode, max_steps=scenario.max_steps,
                       obs_boxes=policy.model_config.obs_boxes, seed=EVAL_SEED, auto_reset=False,
                       far_boxes=policy.model_config.far_boxes)
    for a, (anchor, cells) in enumerate(starts):
        for k in range(copies):
            agents = cells if k % 2 == 0 else cells[::-1]
            core.restore(a * copies + k, EnvState(np.array(agents, np.int16), np.array([anchor], np.int16),
                                                  np.zeros(1, bool), np.zeros(2, np.int8), 0))
    success = play_episodes(core, policy, greedy).success
    rate = np.full(layout.walls.shape, np.nan)
    for a, (anchor, _) in enumerate(starts):
        rate[anchor] = success[a * copies : (a + 1) * copies].mean()
    return rate


def anchor_table(box0: np.ndarray, delivered: np.ndarray, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """(failed, started) int [H, W]: per start anchor, the boxes not delivered and the boxes started there."""
    failed = np.zeros((height, width), np.int64)
    started = np.zeros((height, width), np.int64)
    rows, cols = box0[..., 0].ravel(), box0[..., 1].ravel()
    np.add.at(started, (rows, cols), 1)
    np.add.at(failed, (rows, cols), (~delivered).ravel().astype(np.int64))
    return failed, started


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, required=True,
                        help="a policy .safetensors file, a run directory or a learner checkpoint ckpt_*.pt")
    parser.add_argument("--scenario", default="close-1b2a-10")
    parser.add_argument("--map-seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--sample", action="store_true", help="sample actions instead of the greedy ones")
    parser.add_argument("--pushers-in-place", action="store_true",
                        help="success from every anchor with the agents on its push cells (module docstring)")
    parser.add_argument("--copies", type=int, default=100, help="episodes per anchor with --pushers-in-place")
    parser.add_argument("--json", type=Path, help="write the tables and counts here")
    args = parser.parse_args(argv)
    if not args.checkpoint.exists():
        print(f"error: no policy at {args.checkpoint}", file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    if args.pushers_in_place:
        rate = from_pushers_in_place(args.checkpoint, args.scenario, args.map_seed, args.copies, not args.sample)
        potential = BoxPushCore(build_layout(get_scenario(args.scenario), args.map_seed), n_envs=1).potential
        rows, cols = np.flatnonzero(~np.isnan(rate).all(axis=1)), np.flatnonzero(~np.isnan(rate).all(axis=0))
        print(f"{args.checkpoint} on {args.scenario}: {'sampled' if args.sample else 'greedy'} success from the "
              f"pushers in place, per anchor (pushes to the goal in brackets), {args.copies} episodes each")
        print("      " + " ".join(f"{c:>8}" for c in cols))
        for r in rows:
            cells = ["     .  " if np.isnan(rate[r, c]) else f"{rate[r, c]:>4.2f}({potential[r, c]})" for c in cols]
            print(f"{r:>5} " + " ".join(f"{cell:>8}" for cell in cells))
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps({"checkpoint": str(args.checkpoint), "scenario": args.scenario,
                                             "greedy": not args.sample, "copies": args.copies,
                                             "success_by_anchor": np.where(np.isnan(rate), None, rate).tolist()}))
        return 0
    records = play(args.checkpoint, args.scenario, args.map_seed, args.episodes, greedy=not args.sample)
    scenario = get_scenario(args.scenario)
    success = records["delivered"].all(axis=1)
    failed = ~success
    print(f"{args.checkpoint} on {args.scenario}: success {success.mean():.1%} over {args.episodes} episodes")
    failed_at, started_at = anchor_table(records["box0"], records["delivered"], scenario.height, scenario.width)
    used_rows = np.flatnonzero(started_at.any(axis=1))
    used_cols = np.flatnonzero(started_at.any(axis=0))
    print("boxes not delivered / started, by start anchor (rows x columns):")
    print("      " + " ".join(f"{c:>6}" for c in used_cols))
    for r in used_rows:
        cells = [f"{failed_at[r, c]:>2}/{started_at[r, c]:<3}" if started_at[r, c] else "   .  " for c in used_cols]
        print(f"{r:>5} " + " ".join(cells))
    never_moved = int((failed & (records["moves"] == 0)).sum())
    frozen = int((failed & records["frozen"]).sum())
    collided = int((failed & records["collided"]).sum())
    cycled = int((failed & records["cycled"]).sum())
    print(f"failed episodes {int(failed.sum())}: box never moved {never_moved}, "
          f"agents frozen over the last {FROZEN_STEPS} steps {frozen}, still moving {int(failed.sum()) - frozen}; "
          f"the last joint move sends two agents into one cell (or swaps them) in {collided}; "
          f"a state repeats within the last {CYCLE_STEPS} steps (a cycle, frozen ones included) in {cycled}")
    periods = np.bincount(records["period"][failed], minlength=2)[1:]
    sure_cycles = float(records["tail_confidence"][failed & records["cycled"]].mean()) if cycled else float("nan")
    sure_wins = float(records["confidence"][success].mean()) if success.any() else float("nan")
    print(f"cycle periods (1, 2, 3, ... steps): {periods.tolist()}; the policy's probability of its greedy moves, "
          f"mean over the cycles' last {CYCLE_STEPS} steps {sure_cycles:.2f}, over the episodes it wins {sure_wins:.2f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({
            "checkpoint": str(args.checkpoint), "scenario": args.scenario, "episodes": args.episodes,
            "greedy": not args.sample, "success_rate": float(success.mean()),
            "failed_by_anchor": failed_at.tolist(), "started_by_anchor": started_at.tolist(),
            "failed": int(failed.sum()), "never_moved": never_moved, "frozen": frozen, "collided": collided,
            "cycled": cycled, "cycle_periods": periods.tolist(), "cycle_confidence": sure_cycles,
            "win_confidence": sure_wins,
        }, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
