"""Branch a training run at one of its checkpoints: a new run directory that resumes from there with other settings.

A branch that changes one setting from update N on starts from the original's weights and learner state (its
environments restart), so it is compared with the original from the same point: the experiment behind
``close-2b4a-14``'s learning-rate findings (docs/LEARNING.md, ninth session).

    python benchmarks/branch_run.py SRC_RUN DST_RUN --at N [--set KEY=VALUE ...] [--episodes 500]

copies SRC_RUN's config and its checkpoints up to ``ckpt_N`` into DST_RUN (which must not exist), keeps the
metrics and periodic evaluations of the updates up to N (so that the branch's curves start as the original's),
then runs ``sosmarl train --resume DST_RUN --set ...`` and ``sosmarl eval`` (greedy, ``--episodes``) of its final
policy and newest checkpoint into DST_RUN/eval_final.json and eval_newest.json, as benchmarks/service_seeds.sh does.
The run store (SRC_RUN/runstore) is not copied: the branch writes its own.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOSMARL = ROOT / ".venv" / "bin" / "sosmarl"
_CHECKPOINT = re.compile(r"ckpt_(\d+)\.pt$")
_RECORDS = {"metrics.jsonl": "updates", "eval.jsonl": "version"}
"""The per-update record files of a run directory and the field that says which update wrote each record."""


def branch(source: Path, target: Path, at: int) -> list[Path]:
    """Make ``target`` a copy of run ``source`` as it stood after update ``at`` (its checkpoint must exist);
    returns the checkpoints copied, oldest first."""
    if target.exists():
        raise SystemExit(f"error: {target} exists; a branch starts in a new directory")
    numbered = sorted((int(m.group(1)), p) for p in (source / "checkpoints").glob("ckpt_*.pt")
                      if (m := _CHECKPOINT.search(p.name)))
    kept = [p for n, p in numbered if n <= at]
    if at not in {n for n, _ in numbered}:
        raise SystemExit(f"error: {source} has no checkpoint of update {at} (checkpoints/ckpt_{at:09d}.pt)")
    (target / "checkpoints").mkdir(parents=True)
    shutil.copy2(source / "config.yaml", target / "config.yaml")
    for path in kept:
        shutil.copy2(path, target / "checkpoints" / path.name)
    for name, key in _RECORDS.items():
        if (source / name).exists():
            lines = [line for line in (source / name).read_text().splitlines()
                     if line.strip() and json.loads(line).get(key, 0) <= at]
            (target / name).write_text("".join(f"{line}\n" for line in lines))
    return [target / "checkpoints" / p.name for p in kept]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", type=Path)
    parser.add_argument("target", type=Path)
    parser.add_argument("--at", type=int, required=True, help="the update whose checkpoint the branch starts from")
    parser.add_argument("--set", dest="settings", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--episodes", type=int, default=500)
    args = parser.parse_args(argv)
    if not (args.source / "config.yaml").exists():
        print(f"error: {args.source} is not a run directory (no config.yaml)", file=sys.stderr)
        return 2
    checkpoints = branch(args.source, args.target, args.at)
    scenario = re.search(r"^scenario: *(\S+)", (args.target / "config.yaml").read_text(), re.M)
    sets = [arg for setting in args.settings for arg in ("--set", setting)]
    with open(f"{args.target}.log", "w") as log:
        done = subprocess.run([str(SOSMARL), "train", "--resume", str(args.target), *sets], stdout=log,
                              stderr=subprocess.STDOUT, check=False)
    if done.returncode != 0:
        print(f"error: the resumed run failed (see {args.target}.log)", file=sys.stderr)
        return done.returncode
    newest = sorted((args.target / "checkpoints").glob("ckpt_*.pt"), key=lambda p: p.name)[-1]
    for policy, out in ((args.target / "policy.safetensors", "eval_final.json"), (newest, "eval_newest.json")):
        result = subprocess.run([str(SOSMARL), "eval", "--checkpoint", str(policy), "--scenario",
                                 scenario.group(1) if scenario else "", "--episodes", str(args.episodes), "--json"],
                                capture_output=True, text=True, check=True)
        (args.target / out).write_text(result.stdout)
    print(f"branched {args.source} at update {args.at} ({len(checkpoints)} checkpoints) into {args.target}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
