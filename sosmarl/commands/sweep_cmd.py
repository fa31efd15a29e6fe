"""``sosmarl sweep``: a hyperparameter search over run-config keys on Ray Tune, with ASHA early stopping.

Every trial is one training run of the service (``actors.sweep_trial``); the sweep file's format and its
checks are in ``actors.sweep``; the results table and the best config in ``actors.sweep_results``.
OUT holds ``sweep.yaml`` (the sweep, self-contained, which ``--resume`` reads), ``tune/`` (Tune's
experiment), ``runs/<trial>/`` (each trial's run directory), ``results.csv``, ``results.json`` and
``best_config.yaml``. docs/OPERATIONS.md, "Sweeps".
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from sosmarl.errors import UserError

if TYPE_CHECKING:
    from actors.run_config import RunConfig
    from actors.sweep import SweepSpec

NAME = "sweep"
SPEC_NAME, EXPERIMENT_NAME = "sweep.yaml", "tune"


def add_parser(subparsers: argparse._SubParsersAction) -> str:
    parser = subparsers.add_parser(
        NAME,
        help="hyperparameter search over run-config keys on Ray Tune (ASHA early stopping)",
        description="Sample trials from the sweep file's search space, train each with the service for the "
        "budget of env steps (--parallel at a time), stop the weak ones early with ASHA on the periodic greedy "
        "evaluations, and write the results table (sorted by the final metric) and the best trial's run config "
        "(for `sosmarl train --config`) under --out. Resumable with --resume. docs/OPERATIONS.md, \"Sweeps\".",
    )
    parser.add_argument("--config", type=Path, metavar="SWEEP.yaml",
                        help="the sweep file (configs/sweeps/ has examples); with --resume optional")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR",
                        help="where the sweep, its trials' run directories and its results go")
    parser.add_argument("--address", metavar="ADDR",
                        help="join this Ray cluster ('auto' or host:port; also RAY_ADDRESS) instead of a local one")
    parser.add_argument("--parallel", type=int, metavar="K",
                        help="trials trained at once (default 1; on 2 cores 1 or 2, on a cluster as many as it holds); "
                        "a resumed sweep keeps its own")
    parser.add_argument("--resume", action="store_true",
                        help="continue the sweep in --out (Tune's restore): finished trials are kept, "
                        "interrupted ones continue from their checkpoints, the rest are started")
    return NAME


def _spec(args: argparse.Namespace) -> SweepSpec:
    """The sweep to run: the file's, or on --resume the copy in OUT (which a --config must match)."""
    from actors.sweep import SweepError, load_sweep
    from actors.run_config import scenario_config

    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {str(out)!r} is a file, not a directory")
    stored = out / SPEC_NAME
    given = None if args.config is None else load_sweep(args.config, scenario_config)
    if not args.resume:
        if given is None:
            raise UserError("--config SWEEP.yaml is required (or --resume to continue the sweep in --out)")
        if stored.exists() or (out / EXPERIMENT_NAME).exists():
            raise UserError(f"--out {str(out)!r} already holds a sweep; continue it with --resume or choose "
                            "another --out")
        return given
    if not stored.is_file():
        raise UserError(f"--resume: {str(out)!r} holds no sweep ({SPEC_NAME} is missing)")
    spec = load_sweep(stored)
    if given is not None and given.as_data() != spec.as_data():
        raise SweepError(f"--resume: {str(args.config)!r} is not the sweep in {str(out)!r}; drop --config to "
                         "continue that one")
    return spec


def _check_resources(config: RunConfig, address: str, parallel: int) -> None:
    """One trial's service fits the local cluster (else Tune would wait for ever); say how many fit at once."""
    from actors.sweep_trial import trial_bundles
    from sosmarl import preflight

    if address:
        preflight.check_ray_address(address, "--address")
        return
    preflight.check_local_gpus(config.cluster.learner_num_gpus)
    cpus = float(config.cluster.num_cpus or os.cpu_count() or 1)
    need = sum(bundle.get("CPU", 0.0) for bundle in trial_bundles(config))
    if need > cpus + 1e-9:
        raise UserError(f"one trial's service asks for {need:g} CPUs (learner, rollout and probe workers), more "
                        f"than the local cluster's {cpus:g}; lower rollout.num_workers or *.num_cpus in the sweep")
    if parallel > 1 and need * parallel > cpus + 1e-9:
        print(f"note: --parallel {parallel}, but {parallel} trials ask for {need * parallel:g} CPUs and the local "
              f"cluster has {cpus:g}: at most {int(cpus // need) if need else parallel} run at once",
              file=sys.stderr)


def _tuner(spec: SweepSpec, config: RunConfig, out: Path, address: str, parallel: int, resume: bool) -> Any:
    from ray import tune
    from ray.tune.schedulers import ASHAScheduler, FIFOScheduler
    from ray.tune.search.basic_variant import BasicVariantGenerator

    from actors.sweep_trial import TrialPlan, param_space, trainable

    trial = trainable(TrialPlan(spec, (out / "runs").resolve(), address), config)
    experiment = (out / EXPERIMENT_NAME).resolve()
    if resume:
        if not tune.Tuner.can_restore(str(experiment)):
            raise UserError(f"--resume: {str(out)!r} holds no Tune experiment to restore ({experiment})")
        return tune.Tuner.restore(str(experiment), trainable=trial, resume_unfinished=True, resume_errored=True)
    asha = spec.asha
    scheduler = (FIFOScheduler() if asha is None else
                 ASHAScheduler(time_attr="env_steps", max_t=spec.budget_steps, grace_period=asha.grace_steps,
                               reduction_factor=asha.reduction_factor))
    return tune.Tuner(
        trial, param_space=param_space(spec),
        # --parallel is the generator's own limit: Tune ignores max_concurrent_trials beside a generator instance
        tune_config=tune.TuneConfig(metric=spec.metric, mode=spec.mode, scheduler=scheduler, num_samples=spec.trials,
                                    reuse_actors=False,
                                    search_alg=BasicVariantGenerator(max_concurrent=parallel, random_state=spec.seed)),
        run_config=tune.RunConfig(name=EXPERIMENT_NAME, storage_path=str(out.resolve()), verbose=1,
                                  failure_config=tune.FailureConfig(max_failures=0)),
    )


def run(args: argparse.Namespace) -> int:
    from actors.sweep import check_sweep

    if args.parallel is not None and args.parallel < 1:
        raise UserError(f"--parallel must be >= 1, got {args.parallel}")
    if args.resume and args.parallel is not None:  # Tune restores the search with its concurrency limit
        print("note: a resumed sweep trains as many trials at once as when it started; --parallel is ignored",
              file=sys.stderr)
    args.parallel = args.parallel or 1
    spec = _spec(args)
    address = args.address or os.environ.get("RAY_ADDRESS", "")
    config = check_sweep(spec, address)  # everything a trial may get is checked here, before Ray
    _check_resources(config, address, args.parallel)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    if not args.resume:
        (out / SPEC_NAME).write_text(yaml.safe_dump(spec.as_data(), sort_keys=False))
    at_once = "as many at once as it started with" if args.resume else f"{args.parallel} at a time"
    print(f"{'resuming the ' if args.resume else ''}sweep: {spec.total_trials} trials of {spec.budget_steps:,} env steps on "
          f"{spec.scenario}, {at_once}, ASHA on {spec.metric} ({spec.mode})" + ("" if spec.asha else " off")
          + f", into {out}", file=sys.stderr)

    from actors.cluster import start_ray, stop_ray
    from actors.sweep_results import (config_rows, config_table_lines, rows_from_grid, table_lines, write_best_config,
                                      write_results)

    try:
        start_ray(config.cluster)
        grid = _tuner(spec, config, out, address, args.parallel, args.resume).fit()
    finally:
        stop_ray()
    rows = rows_from_grid(grid, spec)
    print("\n".join(table_lines(rows, spec)))
    if spec.seeded:
        print("\nby config, mean over the seeds:")
        print("\n".join(config_table_lines(config_rows(rows, spec), spec)))
    for path in write_results(out, rows, spec):
        print(f"wrote {path}", file=sys.stderr)
    best = write_best_config(out, rows, spec)
    if best is None:
        print("no trial reported an evaluation: no best config", file=sys.stderr)
        return 1
    print(f"wrote {best} (train it: sosmarl train --config {best})", file=sys.stderr)
    unfinished = [r.trial for r in rows if r.status == "error"]
    if unfinished:
        print(f"{len(unfinished)} trials failed ({', '.join(unfinished)}): see {out / EXPERIMENT_NAME}; "
              "--resume runs them again", file=sys.stderr)
    return 0
