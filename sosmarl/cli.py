"""``sosmarl`` command line: parses arguments and dispatches to one command module.

A user mistake (unknown scenario, bad flag value, missing or unreadable file) ends with a
one-line ``error: ...`` on stderr and exit status 2, never a traceback: every package's
bad-input error derives from ``common.input_error.InputError``, the one type caught here.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from collections.abc import Callable, MutableMapping, Sequence
from pathlib import Path

from common.input_error import InputError


def _build_parser() -> tuple[argparse.ArgumentParser, dict[str, Callable[[argparse.Namespace], int]]]:
    # Command modules are imported here, not at module import, so that
    # ``sosmarl --help`` stays fast and pulls in neither torch nor ray.
    from sosmarl.commands import (
        compare_cmd, dashboard_cmd, eval_cmd, render_cmd, runs_cmd, scenarios_cmd, serve_env_cmd, serve_policy_cmd,
        sweep_cmd, train_cmd,
    )

    parser = argparse.ArgumentParser(prog="sosmarl", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    handlers: dict[str, Callable[[argparse.Namespace], int]] = {}
    for module in (scenarios_cmd, render_cmd, train_cmd, eval_cmd, runs_cmd, dashboard_cmd, serve_env_cmd,
                   serve_policy_cmd, compare_cmd, sweep_cmd):
        name = module.add_parser(sub)
        handlers[name] = module.run
    return parser, handlers


PROJECT_ROOT = Path(__file__).resolve().parents[1]


def _writable(folder: Path) -> bool:
    try:
        with tempfile.TemporaryFile(dir=folder):
            return True
    except OSError:
        return False


def configure_numba_cache(environ: MutableMapping[str, str], source_root: Path = PROJECT_ROOT) -> str | None:
    """Point numba's kernel cache at a writable folder when the source tree is not writable; returns it.

    numba caches compiled kernels beside their source files; for a user who cannot write the source tree
    (an installed copy, a shared checkout) its fallbacks can fail with "cannot cache function". An explicit
    ``NUMBA_CACHE_DIR`` is kept; otherwise the user's cache folder, else a private temporary folder.
    Must run before numba is imported (``main`` calls it first).
    """
    if environ.get("NUMBA_CACHE_DIR") or _writable(source_root / "env_server"):
        return None
    base = Path(environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    for folder in (base / "sosmarl" / "numba", Path(tempfile.gettempdir()) / f"sosmarl-numba-{os.getuid()}"):
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError:
            continue
        if _writable(folder):
            environ["NUMBA_CACHE_DIR"] = str(folder)
            return str(folder)
    return None


def main(argv: Sequence[str] | None = None) -> int:
    configure_numba_cache(os.environ)
    parser, handlers = _build_parser()
    args = parser.parse_args(argv)
    try:
        return handlers[args.command](args)
    except InputError as err:  # every package's bad-input error (UserError, ConfigError, CheckpointError, ...)
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader of our output went away (``sosmarl eval --json | head``): stop quietly, as Unix tools do.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
