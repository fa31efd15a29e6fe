"""``sosmarl eval --follow RUN_ID``: evaluate each policy version a run publishes to its run store, as it comes.

The run store notifies followers of each new version (Redis pub/sub; the local store is polled), so this
waits without busy polling, evaluates the newest version (versions published while an evaluation runs are
skipped: the newest is what matters) and stops once the run has ended and its last version is evaluated.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from env_server.scenarios import Scenario
from sosmarl.errors import UserError

WAIT_SECONDS = 5.0
"""Longest wait for a notification before the run's status is looked at again."""


def follow(args: argparse.Namespace, scenario: Scenario) -> int:
    import torch

    from actors.evaluation import evaluate_policy
    from runstore.base import RunStatus, StoreUnavailable
    from sosmarl.policy_files import load_policy
    from sosmarl.commands.runs_cmd import open_cli_store

    store = open_cli_store(args.run_store)
    torch.set_num_threads(1)
    try:
        record = store.run(args.follow)
        if record is None:
            raise UserError(f"no run {args.follow!r} in the {store.description}")
        map_seed = args.map_seed if args.map_seed is not None else int(record.config.get("map_seed", 0))
        print(f"following {args.follow} in the {store.description}", file=sys.stderr, flush=True)
        version = -1
        with tempfile.TemporaryDirectory() as folder:
            weights = Path(folder) / "policy.safetensors"
            while True:
                published = store.wait_for_policy(args.follow, version, WAIT_SECONDS)
                if published is None:
                    current = store.run(args.follow)
                    if current is None or store.effective_status(current)[0] is not RunStatus.RUNNING:
                        return 0  # ended (or lost) and its last version is evaluated
                    continue
                version = published.version
                weights.write_bytes(published.data)
                result = evaluate_policy(load_policy(weights), version, scenario, map_seed, args.episodes,
                                         seed=args.seed, greedy=not args.sample)
                summary = {"run_id": args.follow, "scenario": scenario.name, "greedy": not args.sample,
                           "seed": args.seed, "map_seed": map_seed, **result.summary()}
                if args.json:
                    print(json.dumps(summary), flush=True)
                else:
                    lo, hi = summary["success_ci95"]
                    print(f"version {version}: success {result.success_rate:.1%} [{lo:.1%}, {hi:.1%}], reach "
                          f"{result.reach_rate:.1%}, return {result.mean_return:.2f} over {args.episodes} episodes",
                          flush=True)
    except StoreUnavailable as err:
        raise UserError(f"cannot read the run store: {err}") from None
    finally:
        store.close()
