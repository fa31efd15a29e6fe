"""The uniform average of a run's last checkpoints as a policy file (stochastic weight averaging, offline).

    .venv/bin/python benchmarks/average_checkpoints.py RUN_DIR OUT.safetensors --last 25 [--of ema|newest]
    .venv/bin/sosmarl eval --checkpoint OUT.safetensors --scenario SCENARIO --episodes 500 --json

Averages the policy weights of the ``--last`` K checkpoints of ``RUN_DIR/checkpoints`` (every
``limits.checkpoint_every`` updates; keep them with ``limits.keep_checkpoints``): each checkpoint's moving
average of the weights (``--of ema``, what the run evaluates and ships with ``learner.ema_decay``) or its newest
weights (``--of newest``). The file carries the run's policy metadata (scenario, map seed, run config) from
``RUN_DIR/policy.safetensors`` when the run has one. Prints the checkpoints it read.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from actors.run_config import load_run_config  # noqa: E402
from learner.checkpoint import load_checkpoint  # noqa: E402
from learner.policy import Policy  # noqa: E402
from learner.policy_average import uniform_average  # noqa: E402
from learner.weights_io import policy_bytes, read_metadata, with_metadata  # noqa: E402

OWN_KEYS = {"format", "schema_version", "policy_version", "model_config", "grouping_config"}
"""The metadata entries ``policy_bytes`` writes itself."""


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a run directory of sosmarl train")
    parser.add_argument("out", type=Path, help="the policy file to write")
    parser.add_argument("--last", type=int, default=25, help="checkpoints to average (the newest K)")
    parser.add_argument("--of", choices=("ema", "newest"), default="ema", help="which weights of each checkpoint")
    args = parser.parse_args()
    paths = sorted((args.run / "checkpoints").glob("ckpt_*.pt"))[-args.last:]
    if args.last < 1 or not paths:
        print(f"error: no checkpoints to average in {args.run / 'checkpoints'} (--last {args.last})", file=sys.stderr)
        return 2
    if not (args.run / "config.yaml").is_file():
        print(f"error: {args.run} is not a run directory (no config.yaml)", file=sys.stderr)
        return 2
    config = load_run_config(args.run / "config.yaml")
    states, version = [], 0
    for path in paths:
        learner = load_checkpoint(path)["learner"]
        key = "policy_average" if args.of == "ema" and "policy_average" in learner else "policy"
        states.append(learner[key])
        version = int(learner["version"])
    policy = Policy(config.model, config.grouping, seed=config.seed)
    policy.load_state_dict(uniform_average(states))
    shipped = args.run / "policy.safetensors"
    metadata = (read_metadata(shipped.read_bytes()) if shipped.is_file()
                else {"scenario": config.scenario, "map_seed": str(config.map_seed)})
    data = with_metadata(policy_bytes(policy, version), {k: v for k, v in metadata.items() if k not in OWN_KEYS})
    tmp = args.out.with_suffix(args.out.suffix + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, args.out)  # atomic: a reader never sees half a file
    print(f"averaged the {args.of} weights of {len(paths)} checkpoints ({paths[0].name} .. {paths[-1].name}) "
          f"into {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
