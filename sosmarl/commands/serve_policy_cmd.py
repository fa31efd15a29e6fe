"""``sosmarl serve-policy``: serve a trained policy over gRPC (``sosmarl.v1.PolicyService``, docs/WIRE.md)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from sosmarl.commands.serve_common import add_listen_flags, serve_until_stopped, transport_config
from sosmarl.errors import UserError

if TYPE_CHECKING:
    from learner.policy import Policy

NAME = "serve-policy"
DEFAULT_PORT = 50052


def add_parser(subparsers: argparse._SubParsersAction) -> str:
    parser = subparsers.add_parser(
        NAME,
        help="serve a trained policy over gRPC (Act on a batch of observations, GetConfig)",
        description="Serve sosmarl.v1.PolicyService from a policy .safetensors file, a run directory or a "
        "learner checkpoint. With --watch RUN_DIR each newly written version of that run (its checkpoints, "
        "its final policy) is served as soon as it appears, without a restart.",
    )
    parser.add_argument("--checkpoint", required=True, type=Path, metavar="PATH",
                        help="policy weights: a .safetensors file, a run directory or RUN_DIR/checkpoints/ckpt_*.pt")
    parser.add_argument("--watch", type=Path, metavar="RUN_DIR",
                        help="run directory to poll for newer policy versions")
    parser.add_argument("--poll", type=float, default=1.0, metavar="S", help="seconds between polls (default 1)")
    parser.add_argument("--max-agents", type=int, default=20_000, metavar="N",
                        help="copies x agents one Act call may ask for (default 20000)")
    add_listen_flags(parser, DEFAULT_PORT)
    return NAME


def load_versioned(path: Path) -> tuple[Policy, int]:
    """A policy and its version from a weights file, a run directory or a learner checkpoint."""
    from learner.checkpoint import CheckpointError, load_checkpoint
    from learner.policy import Policy
    from sosmarl.commands.render_cmd import load_policy

    source = path
    if path.is_dir():
        from learner.serving import newest_weights

        source = newest_weights(path) or path / "policy.safetensors"
    policy = load_policy(source)  # UserError naming the file when it does not load
    if source.suffix == ".pt":
        try:
            version = int(load_checkpoint(source)["learner"]["version"])
        except (CheckpointError, KeyError, TypeError, ValueError) as err:
            raise UserError(f"{str(source)!r} carries no policy version ({err})") from None
    else:
        version = int(Policy.metadata_of(source.read_bytes()).get("policy_version", 0))
    return policy, version


def run(args: argparse.Namespace) -> int:
    transport = transport_config(args)
    if args.watch is not None and not args.watch.is_dir():
        raise UserError(f"--watch {str(args.watch)!r} is not a run directory")
    if args.poll <= 0 or args.max_agents < 1:
        raise UserError(f"--poll must be > 0 and --max-agents >= 1, got {args.poll} and {args.max_agents}")
    import torch

    from learner.serving import PolicyServer, ServedPolicy
    from protos.convert import POLICY_SERVICE_NAME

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
