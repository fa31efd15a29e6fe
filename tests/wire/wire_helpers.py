"""Shared set-up of the wire tests: a small map, the test certificate, a ``sosmarl`` command in its own process."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

SMALL_MAP = """
##########
#A.......#
#..BB....#
#..BB....#
#........#
#......GG#
#.A......#
##########
"""
"""Two agents, one box, 8x10 cells: a fast world for the service tests."""

TLS_CERT = Path(__file__).resolve().parent / "tls" / "cert.pem"
"""Self-signed certificate for localhost and 127.0.0.1 (tests/wire/tls/README.md)."""
TLS_KEY = TLS_CERT.with_name("key.pem")
"""Its private key (public: for these tests only)."""


@contextmanager
def sosmarl_process(*argv: str) -> Iterator[subprocess.Popen[str]]:
    """``python -m sosmarl ARGV`` from the repository root, its stdout and stderr piped (unbuffered), killed
    at the end unless the test ended it."""
    proc = subprocess.Popen([sys.executable, "-m", "sosmarl", *argv], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
