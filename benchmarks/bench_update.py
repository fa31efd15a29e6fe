"""Where one learner update's time goes: its phases (``UpdateStats.phases``) per precision, interleaved.

    .venv/bin/python benchmarks/bench_update.py --config configs/close-1b2a-10.yaml --updates 20

Makes a few real batches with a RolloutWorker of the run config (the default recipe unless ``--config``
or ``--set`` say otherwise), then runs ``--updates`` updates of one Learner per precision on them, the
precisions alternating update by update so that they see the same load, on one torch thread. Prints the
median milliseconds of each phase (prepare, targets, pre_pass, epochs, replay, polyak) and of the whole
update, per precision, and the ratio to the first precision.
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
    args = parser.parse_args()
    torch.set_num_threads(1)
    config = load_run_config(args.config, args.settings)
    scenario = resolve_scenario(config)
    settings = RolloutSettings(config.rollout.envs_per_worker, config.rollout.length, seed=1, map_seed=config.map_seed)
    worker = RolloutWorker(0, scenario, settings, config.model, config.grouping)
    batches = [worker.rollout() for _ in range(4)]
    precisions = [Precision(p.strip()) for p in args.precisions.split(",")]
    learners = {}
    for precision in precisions:
        torch.manual_seed(config.seed)
        learner_config = config.learner.replace(precision=precision)
        learners[precision] = Learner(Policy(config.model, config.grouping, seed=config.seed), learner_config,
                                      config.loss, seed=config.seed)
    phases: dict[Precision, list[dict[str, float]]] = {p: [] for p in precisions}
    for i in range(args.updates + 2):  # two warm-up updates each (allocations, the replay filling)
        for precision, learner in learners.items():
            batch = dataclasses.replace(batches[i % len(batches)], policy_version=learner.version)
            stats = learner.update(batch)
            if i >= 2:
                phases[precision].append({**stats.phases, "total": stats.seconds})
    print(f"bench_update: {platform.machine()} {platform.processor() or ''}, {os.cpu_count()} CPUs, torch "
          f"{torch.__version__}, 1 thread, native bf16 {native_bf16(torch.device('cpu'))}; scenario "
          f"{config.scenario}, batch {batches[0].env_steps} env steps x {batches[0].n_agents} agents, "
          f"{config.learner.epochs} epochs x {config.learner.minibatches} minibatches + "
          f"{config.learner.replay_steps} replay steps of {config.learner.replay_rows} rows")
    names = list(phases[precisions[0]][0])
    medians = {p: {n: statistics.median(r[n] for r in rows) * 1e3 for n in names} for p, rows in phases.items()}
    print("phase     " + "".join(f"{p.value:>10s}" for p in precisions) + "  (median ms per update)")
    for name in names:
        print(f"{name:10s}" + "".join(f"{medians[p][name]:10.1f}" for p in precisions))
    ref = medians[precisions[0]]["total"]
    print("total vs " + precisions[0].value + ": " + ", ".join(
        f"{p.value} {ref / medians[p]['total']:.2f}x faster" for p in precisions[1:]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
