"""``sosmarl serve-policy``: serve a trained policy over gRPC (``sosmarl.v1.PolicyService``, docs/WIRE.md)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from sosmarl.commands.serve_common import add_listen_flags, serve_until_stopped, transport_config
from sosmarl.errors import UserError

if TYPE_CHECKING:
    from learner.policy import Policy
    from protos.transport import TransportConfig
    from runstore.base import RunStore

NAME = "serve-policy"
DEFAULT_PORT = 50052
WAIT_SECONDS = 5.0
"""Longest single wait for a run's first published policy (Ctrl-C ends the wait between two)."""


def add_parser(subparsers: argparse._SubParsersAction) -> str:
    parser = subparsers.add_parser(
        NAME,
        help="serve a trained policy over gRPC (Act on a batch of observations, GetConfig)",
        description="Serve sosmarl.v1.PolicyService from a policy .safetensors file, a run directory or a "
        "learner checkpoint. With --watch RUN_DIR each newly written version of that run (its checkpoints, "
        "its final policy) is served as soon as it appears, without a restart. With --follow RUN_ID instead of "
        "--checkpoint: the run's newest policy published to the run store, and each newer one as it is published.",
    )
    parser.add_argument("--checkpoint", type=Path, metavar="PATH",
                        help="policy weights: a .safetensors file, a run directory or RUN_DIR/checkpoints/ckpt_*.pt")
    parser.add_argument("--watch", type=Path, metavar="RUN_DIR",
                        help="run directory to poll for newer policy versions")
    parser.add_argument("--follow", metavar="RUN_ID",
                        help="instead of --checkpoint: serve the policy RUN_ID publishes to the run store, and each "
                        "newer version as it is published (waits for the first one)")
    from sosmarl.commands.runs_cmd import add_store_argument

    add_store_argument(parser)
    parser.add_argument("--poll", type=float, default=1.0, metavar="S", help="seconds between polls (default 1)")
    parser.add_argument("--max-agents", type=int, default=20_000, metavar="N",
                        help="copies x agents one Act call may ask for (default 20000)")
    add_listen_flags(parser, DEFAULT_PORT)
    return NAME


def load_versioned(path: Path) -> tuple[Policy, int]:
    """A policy and its version from a weights file, a run directory or a learner checkpoint."""
    from learner.checkpoint import CheckpointError, load_checkpoint
    from learner.config import ConfigError
    from learner.weights_io import policy_from_bytes
    from sosmarl.policy_files import load_policy

    source = path
    if path.is_dir():
        from serving.updaters import newest_weights

        source = newest_weights(path) or path / "policy.safetensors"
    if source.suffix == ".pt":  # a checkpoint name is written once (ckpt_<updates>.pt): two reads agree
        policy = load_policy(source)  # UserError naming the file when it does not load
        try:
            version = int(load_checkpoint(source)["learner"]["version"])
        except (CheckpointError, KeyError, TypeError, ValueError) as err:
            raise UserError(f"{str(source)!r} carries no policy version ({err})") from None
        return policy, version
    # The weights and their version from ONE read: a run replaces its policy file while a watcher loads it,
    # and two reads could pair one write's weights with the next one's version (served under the wrong
    # version, and never replaced, since that version then looks current).
    try:
        data = source.read_bytes()
    except OSError as err:
        raise UserError(f"no policy weights at {str(source)!r} ({err.strerror}; give a policy.safetensors file "
                        f"or a run directory)") from None
    try:
        return policy_from_bytes(data)
    except ConfigError as err:
        raise UserError(f"{str(source)!r}: {err}") from None


def _check_sources(args: argparse.Namespace) -> None:
    """Exactly one source of versions: a file (optionally watched) or a run in a run store."""
    if (args.checkpoint is None) == (args.follow is None):
        raise UserError("give one of --checkpoint PATH or --follow RUN_ID")
    if args.follow is not None and args.watch is not None:
        raise UserError("--watch RUN_DIR polls a run directory, --follow RUN_ID a run store: give one of them")
    if args.run_store is not None and args.follow is None:
        raise UserError("--run-store names the store of --follow RUN_ID: give --follow too")


def first_published(store: RunStore, run_id: str) -> tuple[Policy, int, str]:
    """The run's newest published policy; waits for its first one when it has none yet."""
    from learner.config import ConfigError
    from learner.weights_io import policy_from_bytes

    if store.run(run_id) is None:
        raise UserError(f"no run {run_id!r} in the {store.description}")
    published = store.latest_policy(run_id)
    if published is None:
        print(f"waiting for {run_id}'s first published policy in the {store.description}", file=sys.stderr,
              flush=True)
        while published is None:
            published = store.wait_for_policy(run_id, -1, WAIT_SECONDS)
    try:
        policy, _ = policy_from_bytes(published.data)
    except (ConfigError, ValueError) as err:
        raise UserError(f"version {published.version} of {run_id} does not load: {err}") from None
    return policy, published.version, f"{run_id} in the {store.description}"


def _check_limits(args: argparse.Namespace) -> None:
    if args.poll <= 0 or args.max_agents < 1:
        raise UserError(f"--poll must be > 0 and --max-agents >= 1, got {args.poll} and {args.max_agents}")


def run(args: argparse.Namespace) -> int:
    _check_sources(args)
    transport = transport_config(args)
    if args.follow is not None:
        return _serve_followed(args, transport)
    if args.watch is not None and not args.watch.is_dir():
        raise UserError(f"--watch {str(args.watch)!r} is not a run directory")
    _check_limits(args)
    import torch

    from serving.holder import ServedPolicy
    from serving.server import PolicyServer
    from serving.wire import POLICY_SERVICE_NAME

    torch.set_num_threads(1)
    policy, version = load_versioned(args.checkpoint)
    served = ServedPolicy(policy, version, str(args.checkpoint))
    try:
        server = PolicyServer(transport, served, watch=args.watch, loader=load_versioned, poll_s=args.poll,
                              max_agents=args.max_agents)
    except (OSError, RuntimeError, ValueError) as err:
        raise UserError(f"cannot serve on {transport.host}:{transport.port}: {err}") from None
    print(f"policy version {version} from {args.checkpoint}", flush=True)
    return serve_until_stopped(server, POLICY_SERVICE_NAME, transport.host, args.metrics_port)


def _serve_followed(args: argparse.Namespace, transport: TransportConfig) -> int:
    """``--follow RUN_ID``: serve the run's published versions from its run store."""
    from runstore.base import StoreUnavailable
    from sosmarl.commands.runs_cmd import open_cli_store

    store = open_cli_store(args.run_store)
    try:
        _check_limits(args)
        import torch

        from serving.holder import ServedPolicy
        from serving.server import PolicyServer
        from serving.updaters import StoreFollower
        from serving.wire import POLICY_SERVICE_NAME

        torch.set_num_threads(1)
        try:
            policy, version, source = first_published(store, args.follow)
        except StoreUnavailable as err:
            raise UserError(f"cannot read the run store: {err}") from None
        try:
            server = PolicyServer(transport, ServedPolicy(policy, version, source), max_agents=args.max_agents,
                                  follow=lambda holder: StoreFollower(holder, store, args.follow))
        except (OSError, RuntimeError, ValueError) as err:
            raise UserError(f"cannot serve on {transport.host}:{transport.port}: {err}") from None
        print(f"policy version {version} from {source}", flush=True)
        return serve_until_stopped(server, POLICY_SERVICE_NAME, transport.host, args.metrics_port)
    finally:
        store.close()
