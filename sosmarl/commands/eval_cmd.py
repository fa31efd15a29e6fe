"""``sosmarl eval``: evaluate a trained policy on a scenario's own start distribution, with 95% intervals.

Greedy by default (``--sample`` plays the stochastic policy: greedy play can hide partial learning).
The episodes use the environment's own rules and rewards (never the training curriculum or shaping) and
seeds disjoint from every training worker's (``actors.evaluation.EVAL_SEED`` by default).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from sosmarl.errors import UserError

NAME = "eval"
DEFAULT_EPISODES = 100


def add_parser(subparsers: argparse._SubParsersAction) -> str:
    from actors.eval_seed import EVAL_SEED

    parser = subparsers.add_parser(
        NAME,
        help="evaluate a trained policy: success, reach rate and steps to finish with 95%% intervals",
        description="Play N episodes of a scenario with a trained policy (greedy unless --sample) and print "
        "success rate, reach rate and mean steps to finish with 95% confidence intervals.",
    )
    parser.add_argument("--checkpoint", type=Path, metavar="PATH",
                        help="policy weights (a policy .safetensors file, e.g. policies/NAME.safetensors) or a run directory")
    parser.add_argument("--follow", metavar="RUN_ID",
                        help="instead of --checkpoint: evaluate each policy version RUN_ID publishes to the run store, "
                        "as it comes, until the run ends (one line per version)")
    from sosmarl.commands.runs_cmd import add_store_argument

    add_store_argument(parser)
    parser.add_argument("--scenario", required=True, metavar="NAME", help="registry name (see `sosmarl scenarios`)")
    parser.add_argument("--episodes", type=int, default=DEFAULT_EPISODES, metavar="N",
                        help=f"episodes to play (default {DEFAULT_EPISODES})")
    parser.add_argument("--seed", type=int, default=EVAL_SEED, metavar="S",
                        help=f"seed of the evaluation episodes (default {EVAL_SEED}, disjoint from training seeds)")
    parser.add_argument("--map-seed", type=int, default=None, metavar="S",
                        help="seed of the scenario's map (default: the map the policy was trained on, from its "
                        "metadata, else 0)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="settings",
                        help="override a scenario field, e.g. --set max_steps=500 (repeatable)")
    parser.add_argument("--sample", action="store_true", help="sample actions from the policy instead of greedy play")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    parser.add_argument("--no-groups", action="store_true",
                        help="skip the grouping report (how the policy's groups match the counterfactual probe's "
                        "coupled pairs: one probe sweep per episode step)")
    return NAME


def run(args: argparse.Namespace) -> int:
    import torch

    from actors.evaluation import evaluate_policy
    from env_server.scenarios import apply_overrides, get_scenario
    from sosmarl.policy_files import load_policy, trained_map_seed

    if (args.checkpoint is None) == (args.follow is None):
        raise UserError("give one of --checkpoint PATH or --follow RUN_ID")
    if args.episodes < 1:
        raise UserError(f"--episodes must be >= 1, got {args.episodes}")
    if args.seed < 0 or (args.map_seed is not None and args.map_seed < 0):
        raise UserError(f"--seed and --map-seed must be >= 0, got {args.seed} and {args.map_seed}")
    scenario = apply_overrides(get_scenario(args.scenario), args.settings)
    if args.follow is not None:
        from sosmarl.commands.eval_follow import follow

        return follow(args, scenario)
    policy = load_policy(args.checkpoint)
    if args.map_seed is None:
        args.map_seed = trained_map_seed(args.checkpoint)
    torch.set_num_threads(1)
    result = evaluate_policy(policy, -1, scenario, args.map_seed, args.episodes, seed=args.seed, greedy=not args.sample,
                             group_report=not args.no_groups)
    summary = {"checkpoint": str(args.checkpoint), "scenario": scenario.name, "greedy": not args.sample,
               "seed": args.seed, "map_seed": args.map_seed, **result.summary()}
    summary.pop("version", None)
    if args.json:
        print(json.dumps(summary))
        return 0
    lo, hi = summary["success_ci95"]
    rlo, rhi = summary["reach_ci95"]
    print(f"{scenario.name}: {args.episodes} {'greedy' if not args.sample else 'sampled'} episodes "
          f"(seed {args.seed}, map seed {args.map_seed})")
    print(f"  success rate   {result.success_rate:6.1%}   95% CI [{lo:.1%}, {hi:.1%}]")
    print(f"  reach rate     {result.reach_rate:6.1%}   95% CI [{rlo:.1%}, {rhi:.1%}]")
    steps = summary["mean_steps_to_finish"]
    if steps is None:
        print("  steps to finish   -      (no episode finished)")
    else:
        slo, shi = summary["steps_to_finish_ci95"]
        print(f"  steps to finish {steps:6.1f}   95% CI [{slo:.1f}, {shi:.1f}] over the finished episodes")
    print(f"  mean return    {result.mean_return:6.2f}")
    if result.groups is not None:
        print(format_groups(result.groups))
    return 0


def format_groups(groups: dict) -> str:
    """The grouping report as text lines (``actors.group_report``; a rate with nothing to count prints as -)."""
    def rate(value: float | None) -> str:
        return "     -" if value is None else f"{value:6.1%}"

    horizons = groups["group_horizons"]
    lines = [f"  grouping       {groups['grouping']}: {groups['grouped_fraction']:.1%} of agent-steps in groups of 2+",
             f"  group recall   {rate(groups['group_recall'])}   of {groups['coupled_pair_steps']} coupled pair-steps, "
             "grouped at that step",
             f"  group precision{rate(groups['group_precision'])}   of {groups['grouped_pair_steps']} grouped "
             "pair-steps, coupled within the next 10 steps",
             "  by horizon     " + "   ".join(f"h={h}: recall {rate(v['recall']).strip()} precision "
                                             f"{rate(v['precision']).strip()}" for h, v in horizons.items())]
    return "\n".join(lines)
