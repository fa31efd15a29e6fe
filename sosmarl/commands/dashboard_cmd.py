"""``sosmarl dashboard``: serve the run-store dashboard on 127.0.0.1 (one page; no other server needed)."""

from __future__ import annotations

import argparse
import sys

from sosmarl.errors import UserError

NAME = "dashboard"


def check_dashboard_port(port: int, flag: str) -> None:
    """The dashboard's port is a port number and free on loopback (before anything starts)."""
    from sosmarl import preflight

    if not 1 <= port <= 65535:
        raise UserError(f"{flag} {port}: expected a port number (1-65535)")
    preflight.check_port_free(port, flag)


def add_parser(subparsers: argparse._SubParsersAction) -> str:
    from sosmarl.dashboard import DEFAULT_PORT
    from sosmarl.commands.runs_cmd import add_store_argument

    parser = subparsers.add_parser(
        NAME, help="serve a live dashboard of the run store's runs on 127.0.0.1",
        description="Serve one page on 127.0.0.1 with, for each run of the run store: live learning curves "
        "(success, reach, return, losses, entropy), throughput and policy lag, the latest greedy evaluation "
        "and the latest rendered episode of the current policy. Ctrl-C stops it.",
    )
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, metavar="P", help=f"port (default {DEFAULT_PORT})")
    add_store_argument(parser)
    return NAME


def run(args: argparse.Namespace) -> int:
    from sosmarl.dashboard import Dashboard
    from sosmarl.commands.runs_cmd import open_cli_store

    check_dashboard_port(args.port, "--port")
    store = open_cli_store(args.run_store)
    dashboard = Dashboard(store, args.port)
    print(f"dashboard of the {store.description}: {dashboard.url} (Ctrl-C stops it)", file=sys.stderr, flush=True)
    try:
        dashboard.serve_forever()
    finally:
        dashboard.close()
        store.close()
    return 0
