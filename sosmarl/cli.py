"""``sosmarl`` command line: parses arguments and dispatches to one command module.

A user mistake (unknown scenario, bad flag value, missing file) ends with a
one-line ``error: ...`` on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from env_server.errors import BoxPushError
from learner.config_io import ConfigError
from sosmarl.errors import UserError


def _build_parser() -> tuple[argparse.ArgumentParser, dict[str, Callable[[argparse.Namespace], int]]]:
    # Command modules are imported here, not at module import, so that
    # ``sosmarl --help`` stays fast and pulls in neither torch nor ray.
    from sosmarl.commands import eval_cmd, render_cmd, scenarios_cmd, train_cmd

    parser = argparse.ArgumentParser(prog="sosmarl", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    handlers: dict[str, Callable[[argparse.Namespace], int]] = {}
    for module in (scenarios_cmd, render_cmd, train_cmd, eval_cmd):
        name = module.add_parser(sub)
        handlers[name] = module.run
    return parser, handlers


def main(argv: Sequence[str] | None = None) -> int:
    parser, handlers = _build_parser()
    args = parser.parse_args(argv)
    try:
        return handlers[args.command](args)
    except (UserError, BoxPushError, ConfigError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
