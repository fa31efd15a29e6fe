"""``sosmarl compare``: SOS-MARL against its baselines and ablations, in the layout of the paper's tables."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path
from typing import TYPE_CHECKING

from sosmarl.errors import UserError

if TYPE_CHECKING:
    from actors.comparison import Budget

NAME = "compare"


def add_parser(subparsers: argparse._SubParsersAction) -> str:
    parser = subparsers.add_parser(
        NAME,
        help="train and evaluate every algorithm x scenario x seed, then write the paper's tables and curves",
        description="Train every (scenario, algorithm, seed) cell for a budget of env steps and/or minutes, "
        "--parallel at a time (each in its own process; on a Ray cluster with --address), evaluate each final policy, and write Markdown/CSV tables (mean and 95% interval over seeds) and "
        "learning-curve plots under --out. Resumable: cells whose result exists are skipped. The SOS grouping "
        "ablations (single, random, none) join every comparison that names sos. docs/BASELINES.md.",
    )
    parser.add_argument("--algos", default="sos,mappo,qmix", metavar="A,B",
                        help="algorithms: sos, mappo, ippo, qmix, vdn, sos-single, sos-random, sos-none "
                        "(default sos,mappo,qmix)")
    parser.add_argument("--scenarios", metavar="S1,S2", help="registry names, comma-separated (required unless --tables-only)")
    parser.add_argument("--seeds", type=int, default=3, metavar="N", help="seeds per cell (default 3)")
    parser.add_argument("--budget-steps", type=int, metavar="N",
                        help="env steps per cell: the same data for every algorithm, whatever the machine's load")
    parser.add_argument("--budget-minutes", type=float, metavar="M",
                        help="training minutes per cell (with --budget-steps: whichever comes first; one of the two "
                        "is required unless --tables-only)")
    parser.add_argument("--parallel", type=int, default=1, metavar="K",
                        help="cells trained at once, each in a process of its own (default 1: one after another, "
                        "in this process)")
    parser.add_argument("--out", type=Path, default=Path("runs/compare"), metavar="DIR",
                        help="where cells, tables and plots go (default runs/compare)")
    parser.add_argument("--address", metavar="ADDR", help="join this Ray cluster (with --parallel K, K cells at once)")
    parser.add_argument("--set", action="append", default=[], dest="settings", metavar="KEY=VALUE",
                        help="override a run-config key in every cell (repeatable)")
    parser.add_argument("--no-ablations", action="store_true", help="leave the SOS grouping ablations out")
    parser.add_argument("--tables-only", action="store_true", help="only (re)write tables and plots from stored results")
    parser.add_argument("--latency", action="store_true",
                        help="also write Table V (latency of one joint decision, single/none/auto, 10/20/100 agents) "
                        "from benchmarks/bench_model.py")
    return NAME


def _check(args: argparse.Namespace) -> tuple[list[str], list[str], Budget | None]:
    from actors.comparison import Budget, expand_algos
    from env_server.scenarios import get_scenario

    try:
        algos = expand_algos([a.strip() for a in args.algos.split(",") if a.strip()], not args.no_ablations)
    except ValueError as err:
        raise UserError(str(err)) from None
    if args.tables_only:
        return algos, [], None
    if not args.scenarios:
        raise UserError("--scenarios is required (or --tables-only)")
    try:
        budget = Budget(env_steps=args.budget_steps or 0, minutes=args.budget_minutes or 0.0)
    except ValueError as err:
        raise UserError(str(err)) from None
    if args.parallel < 1:
        raise UserError(f"--parallel must be >= 1, got {args.parallel}")
    if args.seeds < 1:
        raise UserError(f"--seeds must be >= 1, got {args.seeds}")
    scenarios = [s.strip() for s in args.scenarios.split(",") if s.strip()]
    for name in scenarios:
        get_scenario(name)  # an unknown scenario fails here, in one line
    return algos, scenarios, budget


def write_latency(out: Path, rounds: int = 5) -> Path:
    """Table V from the model benchmark's inference timing (10/20/100 agents, single / none / auto)."""
    import importlib.util
    import statistics

    root = Path(__file__).resolve().parents[2]
    spec = importlib.util.spec_from_file_location("bench_model", root / "benchmarks" / "bench_model.py")
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    bench.SIZES = (10, 20, 100)
    from learner.config import ModelConfig

    modes = ["single", "none", "auto"]
    times = bench.inference(ModelConfig(), modes, rounds)
    lines = ["## Latency of one joint decision (paper Table V)", "",
             f"Median ms over {rounds} rounds, CPU ({bench.machine()}); the paper's RTX 3090 + 13900K figure in "
             "brackets.", "", "| grouping | 10 agents | 20 agents | 100 agents |", "|---|---|---|---|"]
    for mode in modes:
        cells = [f"{statistics.median(times[(mode, n)]) * 1e3:.1f} [{bench.PAPER_MS[mode][i]:.1f}]"
                 for i, n in enumerate(bench.SIZES)]
        lines.append(f"| {bench.ROW_NAMES[mode]} | " + " | ".join(cells) + " |")
    path = out / "table_latency.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def run(args: argparse.Namespace) -> int:
    algos, scenarios, budget = _check(args)
    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {str(out)!r} is a file")
    from actors.comparison import plan, run_comparison
    from actors.comparison_tables import load_results, write_curves, write_fixed_starts, write_tables
    from actors.marl_eval import write_marl_eval

    if budget is not None:
        from actors.cluster import start_ray, stop_ray
        from actors.run_config import load_run_config
        from sosmarl.commands.compare_cell import train_cell_in_process_of_its_own

        settings = list(args.settings) + ([f"cluster.address={args.address}"] if args.address else [])
        cluster = load_run_config(None, settings).cluster  # a bad --set fails here, before Ray
        cells = plan(scenarios, algos, args.seeds)
        print(f"{len(cells)} cells ({len(scenarios)} scenarios x {len(algos)} algorithms x {args.seeds} seeds) "
              f"of {budget.describe()} each, {args.parallel} at a time, into {out}", file=sys.stderr)
        (out / "cells").mkdir(parents=True, exist_ok=True)
        stop = threading.Event()
        previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            if args.parallel == 1:
                start_ray(cluster)
                for sig in previous:  # ray.init installs its own SIGTERM handler
                    signal.signal(sig, lambda *_: stop.set())
                trained, skipped = run_comparison(cells, out, budget, settings, stop=stop)
            else:  # every cell starts (or joins) Ray in a process of its own
                trained, skipped = run_comparison(cells, out.resolve(), budget, settings, stop=stop,
                                                  train=train_cell_in_process_of_its_own, parallel=args.parallel)
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            stop_ray()
        print(f"trained {trained} cells, skipped {skipped} with results"
              + ("; interrupted: run the same command again to continue" if stop.is_set() else ""), file=sys.stderr)
    written = write_tables(out, algos) + write_fixed_starts(out) + write_curves(out, algos)
    written += write_marl_eval(out, load_results(out), algos)
    if args.latency:
        written.append(write_latency(out))
    for path in written:
        print(f"wrote {path}", file=sys.stderr)
    if not written:
        print(f"no cell results under {out / 'cells'} yet", file=sys.stderr)
    return 0
