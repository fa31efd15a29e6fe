"""How well would a grouping that learned its labels perfectly match the counterfactual truth? (issue 23)

    python benchmarks/label_oracles.py --checkpoint policies/close-2b4a-14.safetensors --scenario close-2b4a-14 \
        [--episodes 200] [--horizons 1 2 3 4] [--sample]

Plays ``--episodes`` evaluation episodes of a policy (greedy unless ``--sample``; the evaluation seeds, one
copy each) and, at every live step, labels every candidate pair three ways:

- the truth of ``sosmarl eval``'s grouping report (docs/PROBE.md: the probe's instantaneous related label > 0);
- the distance grouping's rule (every candidate pair, at Euclidean distance < v, is an edge);
- the reach labels of ``actors.reach_labels`` at each horizon h (``probe.reach_horizon``): reach > 0.

Each rule is then scored as if it were the grouping, with the report's own functions
(``actors.group_report.group_rates``): recall at horizon 0 and precision at horizon 10, the issue's targets
being 0.9 and 0.6. A related net that learned a rule's labels exactly, thresholded at 0 < tau < gamma ** h,
would group as the rule does (before the max-group-size cap), so these are the figures its labels allow: an
oracle, not a trained policy. The policy's own groups are not used; only its play decides the states.

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from actors.eval_seed import EVAL_SEED  # noqa: E402
from actors.evaluation import coupled_pairs, play_episodes  # noqa: E402
from actors.group_report import DEFAULT_PRECISION_HORIZON, group_rates, pair_index, pair_position  # noqa: E402
from actors.probe import ProbeConfig, ProbeWorker  # noqa: E402
from actors.reach_labels import push_sides, reach_steps, walking_distances  # noqa: E402
from env_server.core import BoxPushCore  # noqa: E402
from env_server.scenarios import build_layout, get_scenario  # noqa: E402
from learner.grouping import neighbour_pairs  # noqa: E402
from learner.policy import PolicyOutput  # noqa: E402
from learner.weights_io import load_policy  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True, help="a policy .safetensors (or a checkpoint it loads from)")
    parser.add_argument("--scenario", required=True)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--horizons", type=int, nargs="+", default=[1, 2, 3, 4])
    parser.add_argument("--sample", action="store_true", help="sampled play instead of greedy")
    parser.add_argument("--map-seed", type=int, default=0)
    args = parser.parse_args()
    policy, _ = load_policy(args.checkpoint)
    scenario = get_scenario(args.scenario)
    layout = build_layout(scenario, args.map_seed)
    v = policy.grouping_config.neighbour_distance
    core = BoxPushCore(layout, n_envs=args.episodes, mode=scenario.mode, max_steps=scenario.max_steps,
                       obs_boxes=policy.model_config.obs_boxes, seed=EVAL_SEED, auto_reset=False,
                       far_boxes=policy.model_config.far_boxes)
    truth = ProbeWorker(layout, ProbeConfig(neighbour_distance=v), mode=scenario.mode,
                        obs_boxes=policy.model_config.obs_boxes, far_boxes=policy.model_config.far_boxes)
    n_pairs = len(pair_index(layout.n_agents))
    rules = ["distance", *(f"reach_h{h}" for h in args.horizons)]
    longest = max(args.horizons)
    seen: dict[str, list[np.ndarray]] = {"coupled": [], "live": [], **{rule: [] for rule in rules}}

    def record(out: PolicyOutput, live: np.ndarray) -> None:
        seen["coupled"].append(coupled_pairs(core, truth, out.actions, live))
        seen["live"].append(live.copy())
        marks = {rule: np.zeros((core.n_envs, n_pairs), bool) for rule in rules}
        for e in np.flatnonzero(live):
            state = core.snapshot(int(e))
            pairs = neighbour_pairs(np.asarray(state.agent_pos)[None], v)  # [P, 2] local ids (one copy)
            rows = pair_position(pairs, layout.n_agents)
            marks["distance"][e, rows] = True
            # One search at the largest horizon: distances up to it are exact, so m <= h for every smaller h.
            dist = walking_distances(layout.walls, state.box_pos, state.delivered, state.agent_pos, longest)
            sides = push_sides(layout.walls, core.potential, state.box_pos, state.delivered)
            m = reach_steps(dist, state.agent_pos, sides, pairs, longest)  # [P]
            for h in args.horizons:
                marks[f"reach_h{h}"][e, rows[m <= h]] = True
        for rule in rules:
            seen[rule].append(marks[rule])

    start = time.perf_counter()
    played = play_episodes(core, policy.eval(), not args.sample, before_step=record)
    coupled, live = np.stack(seen["coupled"]), np.stack(seen["live"])  # [T, E, P], [T, E]
    report: dict[str, object] = {
        "checkpoint": args.checkpoint, "scenario": args.scenario, "episodes": args.episodes,
        "greedy": not args.sample, "success_rate": float(played.success.mean()),
        "coupled_pair_steps": int((coupled & live[..., None]).sum()),
        "live_steps": int(live.sum()), "seconds": round(time.perf_counter() - start, 1),
    }
    for rule in rules:
        chosen = np.stack(seen[rule])
        recall, _ = group_rates(coupled, chosen, live, 0)
        _, precision = group_rates(coupled, chosen, live, DEFAULT_PRECISION_HORIZON)
        report[rule] = {"pair_steps": int((chosen & live[..., None]).sum()), "recall": recall,
                        "precision": precision}
    print(json.dumps(report))


if __name__ == "__main__":
    main()
