"""Where one learner update's time goes: its phases (``UpdateStats.phases``) per precision, interleaved.

    .venv/bin/python benchmarks/bench_update.py --config configs/close-1b2a-10.yaml --updates 20

Makes a few real batches with a RolloutWorker of the run config (the default recipe unless ``--config``
or ``--set`` say otherwise), then runs ``--updates`` updates of one Learner per precision on them, the
precisions alternating update by update so that they see the same load, on one torch thread. Prints the
median milliseconds of each phase (prepare, targets, pre_pass, epochs, replay, polyak) and of the whole
update, per precision, and the ratio to the first precision. With ``--variant NAME:KEY=VALUE[,KEY=VALUE]``
(repeatable; learner settings) it compares the run config's learner against each variant instead, in the
first precision, e.g. the memory trained on windows of 8 steps against the stored states:

    .venv/bin/python benchmarks/bench_update.py --config configs/close-2b4a-14.yaml --precisions bf16 \
        --variant bptt8:learner.sequence_length=8
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import statistics
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from actors.rollout import RolloutSettings, RolloutWorker  # noqa: E402
from actors.run_config import load_run_config  # noqa: E402
from actors.wiring import resolve_scenario  # noqa: E402
from learner.policy import Policy  # noqa: E402
from learner.precision import Precision, native_bf16  # noqa: E402
from learner.update import Learner  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, help="run config YAML (default: the built-in defaults)")
    parser.add_argument("--set", action="append", default=[], dest="settings", metavar="KEY=VALUE")
    parser.add_argument("--updates", type=int, default=20, help="timed updates per precision")
    parser.add_argument("--precisions", default="fp32,bf16", help="comma-separated, the first is the reference")
    parser.add_argument("--variant", action="append", default=[], metavar="NAME:KEY=VALUE[,KEY=VALUE]",
                        help="compare the learner with these settings against the run config's (repeatable)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    config = load_run_config(args.config, args.settings)
    scenario = resolve_scenario(config)
    settings = RolloutSettings(config.rollout.envs_per_worker, config.rollout.length, seed=1, map_seed=config.map_seed)
    worker = RolloutWorker(0, scenario, settings, config.model, config.grouping)
    batches = [worker.rollout() for _ in range(4)]
    precisions = [Precision(p.strip()) for p in args.precisions.split(",")]
    if args.variant:
        cells = {"base": config} | {name: load_run_config(args.config, [*args.settings, *extra.split(",")])
                                    for name, _, extra in (v.partition(":") for v in args.variant)}
        learner_configs = {name: cell.learner.replace(precision=precisions[0]) for name, cell in cells.items()}
    else:
        learner_configs = {p.value: config.learner.replace(precision=p) for p in precisions}
    learners = {}
    for name, learner_config in learner_configs.items():
        torch.manual_seed(config.seed)
        learners[name] = Learner(Policy(config.model, config.grouping, seed=config.seed), learner_config,
                                 config.loss, seed=config.seed)
    columns = list(learners)
    phases: dict[str, list[dict[str, float]]] = {c: [] for c in columns}
    for i in range(args.updates + 2):  # two warm-up updates each (allocations, the replay filling)
        for name, learner in learners.items():
            batch = dataclasses.replace(batches[i % len(batches)], policy_version=learner.version)
            stats = learner.update(batch)
            if i >= 2:
                phases[name].append({**stats.phases, "total": stats.seconds})
    print(f"bench_update: {platform.machine()} {platform.processor() or ''}, {os.cpu_count()} CPUs, torch "
          f"{torch.__version__}, 1 thread, native bf16 {native_bf16(torch.device('cpu'))}; scenario "
          f"{config.scenario}, batch {batches[0].env_steps} env steps x {batches[0].n_agents} agents, "
          f"{config.learner.epochs} epochs x {config.learner.minibatches} minibatches + "
          f"{config.learner.replay_steps} replay steps of {config.learner.replay_rows} rows")
    names = list(phases[columns[0]][0])
    medians = {c: {n: statistics.median(r[n] for r in rows) * 1e3 for n in names} for c, rows in phases.items()}
    print("phase     " + "".join(f"{c:>10s}" for c in columns) + "  (median ms per update)")
    for name in names:
        print(f"{name:10s}" + "".join(f"{medians[c][name]:10.1f}" for c in columns))
    ref = medians[columns[0]]["total"]
    print("total vs " + columns[0] + ": " + ", ".join(
        f"{c} {ref / medians[c]['total']:.2f}x faster" for c in columns[1:]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
