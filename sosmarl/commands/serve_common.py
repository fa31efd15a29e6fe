"""What ``sosmarl serve-env`` and ``sosmarl serve-policy`` share: listen flags, token, TLS, the metrics port,
serving until stopped."""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

from sosmarl.errors import UserError

if TYPE_CHECKING:
    from protos.transport import RunningServer, TransportConfig

LOOPBACK = "127.0.0.1"


class Stoppable(Protocol):
    port: int
    running: RunningServer

    def stop(self, grace: float = 1.0) -> None: ...


def add_listen_flags(parser: argparse.ArgumentParser, default_port: int) -> None:
    parser.add_argument("--host", default=LOOPBACK,
                        help=f"address to bind (default {LOOPBACK}: this machine only; 0.0.0.0 for every interface)")
    parser.add_argument("--port", type=int, default=default_port, metavar="P",
                        help=f"TCP port (default {default_port}; 0 picks a free one and prints it)")
    parser.add_argument("--token-file", type=Path, metavar="PATH",
                        help="file holding the shared token every call must carry (authorization: Bearer TOKEN); "
                        "default: $SOSMARL_TOKEN when set, else no check")
    parser.add_argument("--tls-cert", type=Path, metavar="PEM",
                        help="certificate chain: serve TLS only (with --tls-key)")
    parser.add_argument("--tls-key", type=Path, metavar="PEM", help="private key of --tls-cert")
    parser.add_argument("--threads", type=int, default=8, metavar="N", help="worker threads (default 8)")
    parser.add_argument("--metrics-port", type=int, default=None, metavar="P",
                        help=f"serve Prometheus metrics of the calls (sosmarl_grpc_*) on {LOOPBACK}:P/metrics "
                        "(0 picks a free port and prints it; default: none)")


def transport_config(args: argparse.Namespace) -> TransportConfig:
    """The listen settings of the flags, checked before anything heavy is imported."""
    from protos.transport import TOKEN_ENV, TransportConfig

    token = os.environ.get(TOKEN_ENV, "")
    if args.token_file is not None:
        try:
            token = args.token_file.read_text(encoding="utf-8").strip()
        except (OSError, UnicodeDecodeError) as err:
            raise UserError(f"--token-file {str(args.token_file)!r} cannot be read: {err}") from None
        if not token:
            raise UserError(f"--token-file {str(args.token_file)!r} is empty")
    if args.metrics_port is not None and not 0 <= args.metrics_port <= 65535:
        raise UserError(f"--metrics-port must be in 0..65535, got {args.metrics_port}")
    for flag, path in (("--tls-cert", args.tls_cert), ("--tls-key", args.tls_key)):
        if path is not None and not path.is_file():
            raise UserError(f"{flag} {str(path)!r} is not a file")
    try:
        config = TransportConfig(host=args.host, port=args.port, token=token, threads=args.threads,
                                 tls_cert=str(args.tls_cert or ""), tls_key=str(args.tls_key or ""))
    except ValueError as err:
        raise UserError(str(err)) from None
    if not config.loopback and not (config.token and config.tls_cert):
        print(f"warning: serving on {config.host}, reachable from other machines, without "
              f"{'a token' if not config.token else 'TLS (the token travels in clear text)'}", file=sys.stderr)
    return config


def serve_until_stopped(server: Stoppable, what: str, host: str, metrics_port: int | None = None) -> int:
    """Serve the metrics (when given a port), print the addresses, then serve until Ctrl-C or SIGTERM; stop
    gracefully. A metrics port that cannot be bound stops the server again: a one-line error, exit 2."""
    bound = None
    if metrics_port is not None:
        try:
            bound = server.running.serve_metrics(metrics_port, LOOPBACK)  # loopback only: no token guards it
        except OSError as err:
            server.stop(0)
            raise UserError(f"cannot serve metrics on {LOOPBACK}:{metrics_port}: {err.strerror or err}") from None
    print(f"serving {what} on {host}:{server.port}", flush=True)  # tests and scripts read the port from this line
    if bound is not None:
        print(f"metrics on http://{LOOPBACK}:{bound}/metrics", flush=True)
    stop = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        while not stop.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        server.stop()
    print("stopped", file=sys.stderr)
    return 0
