"""The learned grouping's threshold swept at evaluation: success and the grouping report at each tau (issue 23).

    python benchmarks/tau_sweep.py --checkpoint RUN_DIR_OR_FILE --scenario close-2b4a-14 \
        [--taus 0.5 0.6 0.7 0.8 0.9] [--episodes 100] [--sample]

Loads an ``auto``-grouping policy (a policy file, a run directory or a learner checkpoint, as ``sosmarl eval``
takes them), and for each tau makes it act with that threshold (``Policy.acting_tau``, what
``learner.tau_from_heldout`` sets in training) and plays the evaluation episodes with the grouping report
(``actors.evaluation.evaluate_policy``: the same seeds for every tau). Prints one JSON line per tau: success,
``grouped_fraction``, ``group_recall`` (horizon 0) and ``group_precision`` (horizon 10) against the
counterfactual truth. The actor was trained with the run's own threshold, so a tau far from it is also a
shift of the groups the actor sees: read success and the report together.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402

from actors.eval_seed import EVAL_SEED  # noqa: E402
from actors.evaluation import evaluate_policy  # noqa: E402
from env_server.scenarios import get_scenario  # noqa: E402
from learner.config import GroupingMode  # noqa: E402
from sosmarl.policy_files import load_policy, trained_map_seed  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True, type=Path)
    parser.add_argument("--scenario", required=True)
    parser.add_argument("--taus", type=float, nargs="+", default=[0.5, 0.6, 0.7, 0.8, 0.9])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--sample", action="store_true", help="sampled play instead of greedy")
    args = parser.parse_args()
    torch.set_num_threads(1)
    policy = load_policy(args.checkpoint).eval()
    if policy.grouping_config.mode is not GroupingMode.AUTO:
        print(f"error: the policy groups by {policy.grouping_config.mode.value!r}; a tau sweep needs 'auto'",
              file=sys.stderr)
        return 2
    scenario = get_scenario(args.scenario)
    map_seed = trained_map_seed(args.checkpoint)
    trained = policy.acting_tau
    for tau in args.taus:
        policy.acting_tau = tau
        result = evaluate_policy(policy, 0, scenario, map_seed, args.episodes, EVAL_SEED, greedy=not args.sample,
                                 group_report=True).summary()
        keys = ("success_rate", "grouped_fraction", "group_recall", "group_precision", "coupled_pair_steps",
                "grouped_pair_steps")
        print(json.dumps({"tau": tau, "trained_acting_tau": trained, **{k: result.get(k) for k in keys}}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
