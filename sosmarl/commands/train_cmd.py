"""``sosmarl train``: a training run on Ray (a local single-node cluster by default)."""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

from sosmarl.errors import UserError

if TYPE_CHECKING:
    from actors.run_config import RunConfig
    from actors.run_dir import RunDirectory
    from actors.wiring import Progress
    from runstore.buffered import BufferedRunStore
    from sosmarl.dashboard import Dashboard

NAME = "train"
ALGOS = ("sos", "mappo", "ippo", "qmix", "vdn")


def add_parser(subparsers: argparse._SubParsersAction) -> str:
    parser = subparsers.add_parser(
        NAME,
        help="train SOS-MARL on a scenario (local Ray cluster, or --address to join one)",
        description="Train on a scenario with rollout actors, a probe pool and a learner on Ray. Writes "
        "checkpoints, metrics and the final policy under the run directory; Ctrl-C or SIGTERM (`ray job stop`) stops cleanly with a final checkpoint (exit 130 / 143).",
    )
    parser.add_argument("--scenario", metavar="NAME", help="registry name (default: the config's, close-2b4a-30)")
    parser.add_argument("--config", type=Path, metavar="FILE.yaml",
                        help="YAML run config (default: configs/<scenario>.yaml when the project ships one)")
    parser.add_argument("--set", action="append", default=[], dest="settings", metavar="KEY=VALUE",
                        help="override a config key, e.g. --set learner.lr=3e-4 --set rollout.num_workers=4 (repeatable)")
    parser.add_argument("--algo", choices=ALGOS, metavar="ALGO",
                        help="learning algorithm: " + ", ".join(ALGOS) + " (config key `algorithm`, default sos; "
                        "a baseline also sets grouping.mode=none and probe.num_workers=0; docs/BASELINES.md)")
    parser.add_argument("--steps", type=int, metavar="N", help="stop after N environment steps (limits.env_steps)")
    parser.add_argument("--minutes", type=float, metavar="M", help="stop after M minutes (limits.minutes)")
    parser.add_argument("--run-dir", type=Path, metavar="DIR", help="run directory (default runs/<scenario>-<time>)")
    parser.add_argument("--resume", type=Path, metavar="RUN_DIR", help="continue the run in RUN_DIR from its last checkpoint")
    parser.add_argument("--address", metavar="ADDR", help="join this Ray cluster ('auto' or host:port; also RAY_ADDRESS)")
    parser.add_argument("--gif", type=Path, metavar="FILE.gif", help="also render the trained policy to this GIF at the end")
    from sosmarl.dashboard import DEFAULT_PORT
    from sosmarl.commands.runs_cmd import add_store_argument

    add_store_argument(parser)
    parser.add_argument("--dashboard", type=int, nargs="?", const=DEFAULT_PORT, default=None, metavar="PORT",
                        help=f"also serve the live dashboard on 127.0.0.1:PORT (default {DEFAULT_PORT}) while it trains")
    return NAME


def _overrides(args: argparse.Namespace) -> list[str]:
    extra = list(args.settings)
    if getattr(args, "algo", None):
        extra.append(f"algorithm={args.algo}")
        if args.algo != "sos":  # the baselines act per agent and train no scoring nets
            extra += ["grouping.mode=none", "probe.num_workers=0"]
    if args.scenario:
        extra.append(f"scenario={args.scenario}")
    if args.steps is not None:
        if args.steps < 1:
            raise UserError(f"--steps must be >= 1, got {args.steps}")
        extra.append(f"limits.env_steps={args.steps}")
    if args.minutes is not None:
        if args.minutes <= 0:
            raise UserError(f"--minutes must be > 0, got {args.minutes}")
        extra.append(f"limits.minutes={args.minutes}")
    if args.address:
        extra.append(f"cluster.address={args.address}")
    return extra


def _resume_checkpoint(run_dir: RunDirectory) -> Path | None:
    """The checkpoint a resumed run starts from: the newest that loads, with a warning for each skipped one."""
    from learner.checkpoint import readable_checkpoint

    path, skipped = readable_checkpoint(run_dir.checkpoints)  # CheckpointError when none loads: one line, exit 2
    for reason in skipped:
        print(f"warning: {reason}; resuming from an earlier checkpoint", file=sys.stderr)
    if path is not None and skipped:
        print(f"warning: resuming from {path}", file=sys.stderr)
    return path


def check_cluster_requests(config: RunConfig) -> None:
    """On a joined cluster, the learner's GPU request must exist there (a local run checked it before Ray), and
    some node must offer each resource that ``placement`` names."""
    import ray

    from sosmarl import preflight

    address = config.cluster.address or os.environ.get("RAY_ADDRESS", "local")
    if config.cluster.learner_num_gpus > 0:
        preflight.check_cluster_resources(ray.cluster_resources(), {"GPU": config.cluster.learner_num_gpus}, address)
    if config.placement.is_set:
        preflight.check_placement(ray.cluster_resources(), config.placement, address)


def _check_store_spec(flag: str | None) -> str | None:
    """The run store a run writes to (``--run-store``, SOSMARL_RUN_STORE, else local), checked before Ray starts."""
    from runstore.url import check_spec, store_spec

    spec = store_spec(flag)
    check_spec(spec)  # StoreSpecError: one line, exit 2
    return spec


def _open_run_store(spec: str | None, run_dir: RunDirectory, config: RunConfig) -> BufferedRunStore:
    """The run's store behind its outbox; a store that is away now is a warning (the writes wait for it)."""
    from runstore.base import StoreUnavailable
    from runstore.buffered import BufferedRunStore
    from runstore.url import open_store

    backend = open_store(spec, run_dir.root.parent)
    try:
        existing = backend.run(run_dir.root.name)
    except StoreUnavailable as err:
        print(f"warning: {err}; training starts anyway and its records wait for the store", file=sys.stderr)
        existing = None
    if existing is not None and Path(existing.run_dir).resolve() != run_dir.root.resolve():
        backend.close()
        raise UserError(f"the {backend.description} already holds a run {run_dir.root.name!r} from "
                        f"{existing.host}:{existing.run_dir}; give this run another --run-dir name")
    print(f"run store: {backend.description}", file=sys.stderr)
    return BufferedRunStore(backend, config.store)


def _start_dashboard(store: BufferedRunStore, port: int | None) -> Dashboard | None:
    """``--dashboard``: the dashboard of the run's store, served beside the run (reads only)."""
    if port is None:
        return None
    from sosmarl.dashboard import Dashboard

    dashboard = Dashboard(store.backend, port).start()
    print(f"dashboard: {dashboard.url}", file=sys.stderr)
    return dashboard


def _print_progress(progress: Progress) -> None:
    ev = progress.last_eval
    eval_text = f" eval {ev.success_rate:.0%}/{ev.reach_rate:.0%}" if ev is not None else ""
    line = (
        f"\r[{progress.wall_seconds:7.0f}s] steps {progress.env_steps:>10,d} ({progress.steps_per_second:7.0f}/s) "
        f"upd {progress.updates:>5d} ep {progress.episodes:>6d} success {progress.success_rate:4.0%} "
        f"reach {progress.reach_rate:4.0%} ret {progress.mean_return:6.2f} lag {progress.policy_lag:3.1f}"
        f"{eval_text} td {progress.losses.get('td', 0.0):.3f} ent {progress.losses.get('entropy', 0.0):.2f}"
        + (f" curriculum r{progress.curriculum_radius}" if progress.curriculum_radius >= 0 else "")
    )
    end = "" if sys.stderr.isatty() else "\n"
    print(line, end=end, file=sys.stderr, flush=True)


def _config_and_run_dir(args: argparse.Namespace) -> tuple[RunConfig, RunDirectory]:
    """The run config and run directory: the resumed run's own, or a new one (from --config or the scenario's
    recipe, and ``--set``) in a directory that holds no run yet."""
    from actors.run_config import load_run_config
    from actors.run_dir import RunDirectory
    from sosmarl import preflight

    if args.resume is not None:
        if args.config is not None or args.run_dir is not None:
            raise UserError("--resume takes the config and run directory of the run; drop --config/--run-dir")
        if getattr(args, "algo", None):
            raise UserError("--resume continues the run's own algorithm; drop --algo")
        preflight.check_run_directory(args.resume, "--resume")
        run_dir = RunDirectory(args.resume)
        return run_dir.load_config(_overrides(args)), run_dir
    config_path = args.config
    if config_path is None:
        from actors.run_config import RunConfig, scenario_config

        config_path = scenario_config(args.scenario or RunConfig.model_fields["scenario"].default)
        if config_path is not None:
            print(f"config: {config_path} (the recipe of this scenario; --config overrides it)", file=sys.stderr)
    config = load_run_config(config_path, _overrides(args))
    stamp = time.strftime("%Y%m%d-%H%M%S")
    run_dir = RunDirectory(args.run_dir or Path("runs") / f"{config.scenario}-{stamp}")
    preflight.check_run_directory(run_dir.root)
    if run_dir.config_path.exists():
        raise UserError(f"{str(run_dir.root)!r} already holds a run; use --resume {run_dir.root} to continue it")
    return config, run_dir


def _check_before_start(args: argparse.Namespace, config: RunConfig, run_dir: RunDirectory) -> str | None:
    """Every other check of the command line and the config that needs no Ray; returns the run store's spec."""
    from env_server.scenarios import apply_overrides, get_scenario
    from sosmarl import preflight

    apply_overrides(get_scenario(config.scenario), config.scenario_set)  # a bad scenario or override fails here
    if args.gif is not None:
        preflight.check_output_file(args.gif, "--gif", ".gif", created=run_dir.root)
    preflight.check_port_free(config.cluster.metrics_port, "cluster.metrics_port")
    if config.rollout.env_address:  # workers would die one after another against a server that is not there
        from env_server.client import check_env_server

        check_env_server(config.rollout.env_address, config.rollout.env_tls_ca)
    store_spec = _check_store_spec(args.run_store)
    if args.dashboard is not None:
        from sosmarl.commands.dashboard_cmd import check_dashboard_port

        check_dashboard_port(args.dashboard, "--dashboard")
    if not (config.cluster.address or os.environ.get("RAY_ADDRESS")):
        preflight.check_local_gpus(config.cluster.learner_num_gpus)
    elif config.cluster.address:
        preflight.check_ray_address(config.cluster.address, "--address" if args.address else "cluster.address")
    else:
        preflight.check_ray_address(os.environ["RAY_ADDRESS"], "RAY_ADDRESS")
    return store_spec


def _train(args: argparse.Namespace, config: RunConfig, run_dir: RunDirectory, store_spec: str | None,
           resume_from: Path | None, received: list[int]) -> Progress | None:
    """Start Ray, train until the budget, Ctrl-C or SIGTERM (appended to ``received``), stop Ray; None when
    the run failed (a line on stderr says how to continue it)."""
    from actors.cluster import start_ray, stop_ray
    from actors.wiring import CapacityLostError, LearnerDiedError, WeightStoreLostError, run_training
    from runstore.recorder import RunRecorder

    store = _open_run_store(store_spec, run_dir, config)
    dashboard = _start_dashboard(store, args.dashboard)
    run_dir.create(config)
    print(f"run directory: {run_dir.root}", file=sys.stderr)
    stop = threading.Event()

    def request_stop(signum: int, _frame: object) -> None:
        # Ctrl-C and `ray job stop` (SIGTERM) end the run the same way: the update in flight finishes, then
        # the final checkpoint and policy are written. The loop waits at most 0.5 s at a time, so it sees this.
        received.append(signum)
        stop.set()

    previous = {sig: signal.signal(sig, request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        start_ray(config.cluster)
        for sig in previous:  # ray.init installs its own SIGTERM handler (exit 15, no checkpoint): ours again
            signal.signal(sig, request_stop)
        check_cluster_requests(config)
        try:
            return run_training(config, run_dir, resume_from=resume_from, on_progress=_print_progress, stop=stop,
                                recorder=RunRecorder(store, run_dir.root.name, config.store))
        except LearnerDiedError as err:
            print(f"\nerror: the learner died ({err}); continue with "
                  f"`sosmarl train --resume {run_dir.root}`", file=sys.stderr)
        except (WeightStoreLostError, CapacityLostError) as err:
            print(f"\nerror: {err}; continue with `sosmarl train --resume {run_dir.root}`", file=sys.stderr)
        return None
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        stop_ray()
        if dashboard is not None:
            dashboard.close()
        store.close()  # sends what it still holds (bounded wait)


def run(args: argparse.Namespace) -> int:
    # Everything a user can get wrong is checked before torch and Ray are imported (they take seconds).
    config, run_dir = _config_and_run_dir(args)
    store_spec = _check_before_start(args, config, run_dir)
    resume_from = _resume_checkpoint(run_dir) if args.resume is not None else None
    received: list[int] = []
    progress = _train(args, config, run_dir, store_spec, resume_from, received)
    if progress is None:
        return 1
    ev = progress.last_eval
    print(file=sys.stderr)
    if ev is not None:
        print(f"final greedy evaluation over {ev.episodes} episodes: success {ev.success_rate:.0%}, "
              f"reach {ev.reach_rate:.0%}, return {ev.mean_return:.2f}", file=sys.stderr)
    print(f"checkpoints in {run_dir.checkpoints}, policy in {run_dir.policy_path}", file=sys.stderr)
    if args.gif is not None:
        from actors.wiring import resolve_scenario
        from sosmarl.playback import render_checkpoint

        frames = render_checkpoint(run_dir.policy_path, resolve_scenario(config), config.map_seed, args.gif)
        print(f"rendered the trained policy to {args.gif}", file=sys.stderr)
        if config.limits.tensorboard:  # the run's curves end there; its episode goes beside them
            from actors.tensorboard_log import TensorBoardLog

            board = TensorBoardLog(run_dir.tensorboard)
            board.episode(frames, progress.env_steps)
            board.close()
    if not received:
        return 0
    return 143 if received[0] == signal.SIGTERM else 130  # 128 + the signal, as a shell reports it
