"""``sosmarl serve-env``: host box-pushing environments over gRPC (``sosmarl.v1.EnvService``, docs/WIRE.md)."""

from __future__ import annotations

import argparse

from sosmarl.commands.serve_common import add_listen_flags, serve_until_stopped, transport_config
from sosmarl.errors import UserError

NAME = "serve-env"
DEFAULT_PORT = 50051


def add_parser(subparsers: argparse._SubParsersAction) -> str:
    parser = subparsers.add_parser(
        NAME,
        help="host environments over gRPC for remote clients (EnvClient, rollout.env_address)",
        description="Serve sosmarl.v1.EnvService: clients create environments (a scenario or an ASCII map, "
        "E copies each), step, observe, snapshot, restore and branch them. With health checks and server "
        "reflection. Binds 127.0.0.1 unless --host says otherwise.",
    )
    add_listen_flags(parser, DEFAULT_PORT)
    parser.add_argument("--max-envs", type=int, default=64, metavar="N",
                        help="environments hosted at once (default 64)")
    parser.add_argument("--max-agent-slots", type=int, default=200_000, metavar="N",
                        help="sum of copies x agents over every environment (default 200000)")
    parser.add_argument("--idle-timeout", type=float, default=600.0, metavar="S",
                        help="close environments no call has touched for S seconds (default 600; 0 = never)")
    return NAME


def run(args: argparse.Namespace) -> int:
    transport = transport_config(args)
    from env_server.grpc_server import SERVICE_NAME, EnvServer
    from env_server.hosting import HostingConfig

    try:
        hosting = HostingConfig(max_envs=args.max_envs, max_agent_slots=args.max_agent_slots,
                                idle_timeout_s=args.idle_timeout)
    except ValueError as err:
        raise UserError(str(err)) from None
    try:
        server = EnvServer(transport, hosting)
    except (OSError, RuntimeError, ValueError) as err:
        raise UserError(f"cannot serve on {transport.host}:{transport.port}: {err}") from None
    return serve_until_stopped(server, SERVICE_NAME, transport.host, args.metrics_port)
