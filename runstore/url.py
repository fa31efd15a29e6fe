"""Which run store a command uses: ``--run-store`` (or ``SOSMARL_RUN_STORE``), else the local one.

    redis://[[user]:password@]host[:port][/db]   Redis (the password may come from SOSMARL_REDIS_PASSWORD)
    rediss://...?ssl_ca_certs=/path/ca.pem       Redis over TLS
    PATH  or  file:PATH                          the local store rooted at PATH (a runs folder)
"""

from __future__ import annotations

import os
from pathlib import Path
from urllib.parse import urlsplit

from common.input_error import InputError
from runstore.base import RunStore

STORE_ENV = "SOSMARL_RUN_STORE"
REDIS_SCHEMES = ("redis", "rediss")


class StoreSpecError(InputError):
    """A ``--run-store`` value that names no store we can open (the message says what is accepted)."""


def store_spec(flag_value: str | None) -> str | None:
    """The flag's value, else the environment's, else None (the local default)."""
    return flag_value or os.environ.get(STORE_ENV) or None


def check_spec(spec: str | None) -> None:
    """Reject a malformed spec before anything starts (no connection is made here)."""
    if spec is None:
        return
    parts = urlsplit(spec)
    if parts.scheme in REDIS_SCHEMES:
        if not parts.hostname:
            raise StoreSpecError(f"--run-store {spec!r}: a Redis URL needs a host, e.g. redis://127.0.0.1:6379/0")
        try:
            parts.port  # noqa: B018 - raises on a bad port
        except ValueError:
            raise StoreSpecError(f"--run-store {spec!r}: the port is not a number") from None
        db = parts.path.strip("/")
        if db and not db.isdigit():
            raise StoreSpecError(f"--run-store {spec!r}: the database must be a number, got {db!r}")
    elif "://" in spec:
        raise StoreSpecError(f"--run-store {spec!r}: expected redis://, rediss:// or a folder of the local store")


def open_store(spec: str | None, default_root: Path) -> RunStore:
    """The store named by ``spec`` (see the module docstring), the local one at ``default_root`` when None."""
    check_spec(spec)
    if spec is not None and urlsplit(spec).scheme in REDIS_SCHEMES:
        from runstore.redis_store import RedisRunStore  # only Redis users pay for the client import

        return RedisRunStore(spec)
    from runstore.local import LocalRunStore

    root = default_root if spec is None else Path(spec.removeprefix("file:"))
    return LocalRunStore(root)
