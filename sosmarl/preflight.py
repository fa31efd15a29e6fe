"""Checks of a command's inputs that must fail before anything is trained, started or imported heavily.

Each check raises :class:`sosmarl.errors.UserError` with one line naming the input and what would be
accepted; none imports torch or Ray except where the check is about them (a GPU request).
"""

from __future__ import annotations

import errno
import os
import socket
import time
from pathlib import Path

from actors.run_config import RAY_OWN_RESOURCES, PlacementConfig
from sosmarl.errors import UserError


def check_output_file(path: Path, flag: str, suffix: str | None = None, created: Path | None = None) -> None:
    """``path`` can be written: its folder exists and is writable, and it is not a folder itself.

    ``created``: a folder the command itself creates before it writes ``path`` (a run directory); a path
    inside it passes when ``created`` can be made (``check_run_directory`` checks that).
    """
    if suffix is not None and path.suffix.lower() != suffix:
        raise UserError(f"{flag} {str(path)!r} must end in {suffix}")
    if path.is_dir():
        raise UserError(f"{flag} {str(path)!r} is a directory; give a file name")
    parent = path.parent if str(path.parent) else Path(".")
    if created is not None and not parent.exists() and parent.resolve().is_relative_to(created.resolve()):
        return
    if not parent.is_dir():
        raise UserError(f"{flag} {str(path)!r}: the folder {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UserError(f"{flag} {str(path)!r}: the folder {str(parent)!r} is not writable")
    if path.exists() and not os.access(path, os.W_OK):
        raise UserError(f"{flag} {str(path)!r} exists and is not writable")


def check_run_directory(path: Path, flag: str = "--run-dir") -> None:
    """``path`` is (or can become) a run directory: not a file, inside a writable folder."""
    if path.exists() and not path.is_dir():
        raise UserError(f"{flag} {str(path)!r} is a file, not a directory")
    existing = path
    while not existing.exists():  # the nearest folder that exists must let us create the rest
        existing = existing.parent
    if not existing.is_dir():
        raise UserError(f"{flag} {str(path)!r}: {str(existing)!r} is a file, not a directory")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise UserError(f"{flag} {str(path)!r}: {str(existing)!r} is not writable")


def check_port_free(port: int, setting: str, host: str = "127.0.0.1") -> None:
    """Nothing listens on ``host:port`` yet (``port`` 0 means "off" and passes)."""
    if port == 0:
        return
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((host, port))
        except OSError as err:
            why = "is in use" if err.errno == errno.EADDRINUSE else f"cannot be bound ({err.strerror})"
            raise UserError(f"{setting}={port}: port {port} on {host} {why}; pick another one or 0 (off)") from None


def check_local_gpus(requested: float, setting: str = "cluster.learner_num_gpus") -> None:
    """A GPU request of a local run can be met by torch on this machine (imports torch only when asked)."""
    if requested <= 0:
        return
    from learner.device import REMEDY, cuda_problem

    problem = cuda_problem(requested)
    if problem is not None:
        raise UserError(f"{setting}={requested:g}, but on this machine {problem}; {REMEDY}")


def check_cluster_resources(available: dict[str, float], requests: dict[str, float], address: str) -> None:
    """Every resource a run's actors ask for is in the cluster's total (``ray.cluster_resources()``)."""
    for name, amount in requests.items():
        if amount > 0 and available.get(name, 0.0) < amount:
            raise UserError(
                f"the run asks for {amount:g} {name} but the Ray cluster at {address} has "
                f"{available.get(name, 0.0):g}; lower the request (e.g. --set cluster.learner_num_gpus=0) "
                "or add nodes that have it"
            )


def check_placement(available: dict[str, float], placement: PlacementConfig, address: str) -> None:
    """Every custom resource ``placement`` names is offered by some node of the cluster (a typo, or nodes
    started without ``--resources``, would leave that role's actors waiting for ever)."""
    for role, name in placement.named().items():
        if available.get(name, 0.0) <= 0:
            custom = sorted(k for k in available if k not in RAY_OWN_RESOURCES and not k.startswith("node:"))
            raise UserError(
                f"placement.{role}={name!r}: no node of the Ray cluster at {address} offers the resource {name!r} "
                f"(custom resources there: {', '.join(custom) or 'none'}); start the nodes with "
                f"`ray start --resources '{{\"{name}\": N}}'` or clear the setting")


RAY_ADDRESS_WAIT_SECONDS = 20.0
"""How long ``check_ray_address`` keeps trying to connect (a head that is still starting gets this long)."""


def check_ray_address(address: str, setting: str, wait: float = RAY_ADDRESS_WAIT_SECONDS) -> None:
    """Something accepts TCP connections at a ``host:port`` Ray address within ``wait`` seconds.

    ``ray.init`` retries an address where nothing listens for ever; this fails first, in one line naming it.
    "auto", ``ray://`` client addresses and addresses without a port are left to Ray."""
    if address == "auto" or "://" in address or ":" not in address:
        return
    host, _, port_text = address.rpartition(":")
    host = host.strip("[]")
    try:
        port = int(port_text)
    except ValueError:
        raise UserError(f"{setting} {address!r} is not HOST:PORT (the port is not a number)") from None
    deadline = time.monotonic() + wait
    while True:
        try:
            with socket.create_connection((host, port), timeout=2.0):
                return
        except OSError as err:
            if time.monotonic() >= deadline:
                raise UserError(f"no Ray cluster at {setting} {address}: nothing accepted a connection there "
                                f"within {wait:.0f} s ({err.strerror or err}); start the head with "
                                f"`ray start --head --port {port}` or fix the address") from None
            time.sleep(0.5)

