"""Shared set-up of the wire tests: a small map, the test certificate."""

from __future__ import annotations

from pathlib import Path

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
