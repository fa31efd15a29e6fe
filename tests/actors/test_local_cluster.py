"""The local cluster of `sosmarl train` listens on loopback only, with Ray's token authentication on.

A real run (`python -m sosmarl train`, tiny nets, the Prometheus endpoint on) is started; while it trains,
every TCP socket in LISTEN state of its process tree (the driver, GCS, raylet, dashboard process,
autoscaler monitor, dashboard and runtime-env agents, workers) is read from /proc/net/tcp{,6} and
/proc/PID/fd, and each must be bound to a loopback address (docs/OPERATIONS.md, "What a run listens on").
"""

from __future__ import annotations

import base64
import ipaddress
import json
import os
import signal
import socket
from pathlib import Path

import pytest

from tests.sosmarl.train_runs import start_tiny_run, wait_for_updates

TCP_LISTEN = "0A"


def _address(hex_address: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address:
    """An address of /proc/net/tcp (one little-endian word) or tcp6 (four of them)."""
    raw = bytes.fromhex(hex_address)
    words = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
    return ipaddress.ip_address(words)


def listening_sockets() -> dict[int, tuple[str, int]]:
    """Socket inode -> (address, port) of every TCP socket in LISTEN state of this network namespace."""
    found = {}
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            local, state, inode = fields[1], fields[3], int(fields[9])
            if state == TCP_LISTEN:
                address, port = local.split(":")
                found[inode] = (str(_address(address)), int(port, 16))
    return found


def process_tree(root: int) -> set[int]:
    """``root`` and every process descended from it (parents from /proc/PID/stat)."""
    parents = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            parents[int(entry.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    tree, grew = {root}, True
    while grew:
        more = {pid for pid, parent in parents.items() if parent in tree} - tree
        tree |= more
        grew = bool(more)
    return tree


def socket_inodes(pid: int) -> set[int]:
    inodes = set()
    try:
        for fd in Path(f"/proc/{pid}/fd").iterdir():
            try:
                target = os.readlink(fd)
            except OSError:
                continue
            if target.startswith("socket:["):
                inodes.add(int(target[8:-1]))
    except OSError:
        pass
    return inodes


def _name(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/comm").read_text().strip()
    except OSError:
        return "?"


def _is_loopback(address: str) -> bool:
    ip = ipaddress.ip_address(address)
    mapped = getattr(ip, "ipv4_mapped", None)
    return (mapped or ip).is_loopback


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.mark.skipif(not Path("/proc/net/tcp").is_file() or not Path(f"/proc/{os.getpid()}/fd").is_dir(),
                    reason="needs Linux /proc (/proc/net/tcp, /proc/PID/fd) to see which process listens where")
@pytest.mark.ray
@pytest.mark.slow
def test_a_local_run_listens_on_loopback_only(tmp_path: Path) -> None:
    metrics_port = _free_port()
    run_dir = tmp_path / "run"
    proc = start_tiny_run(run_dir, "--set", f"cluster.metrics_port={metrics_port}")
    try:
        wait_for_updates(proc, run_dir)
        listening = listening_sockets()
        bound = {}  # (process name, pid) -> the addresses it listens on
        environ = {}
        gcs_config = {}  # the system config the GCS was started with
        niceness = {}  # (worker process title, pid) -> its scheduling niceness
        for pid in process_tree(proc.pid):
            title = _title(pid)
            nice = _niceness(pid)
            if title.startswith("ray::") and nice is not None:  # Ray's worker processes set this title
                niceness[(title, pid)] = nice
            mine = [listening[inode] for inode in socket_inodes(pid) if inode in listening]
            if mine:
                bound[(_name(pid), pid)] = mine
            if _name(pid) == "gcs_server":  # a C++ binary: its environment block is intact
                environ = dict(item.split("=", 1) for item in
                               Path(f"/proc/{pid}/environ").read_text().split("\0") if "=" in item)
                gcs_config = _system_config(pid)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=120) == 143
    finally:
        if proc.poll() is None:
            proc.kill()
    names = {name for name, _pid in bound}
    assert {"gcs_server", "raylet"} <= names, bound  # the tree is the run's cluster
    public = {key: addresses for key, addresses in bound.items()
              if any(not _is_loopback(address) for address, _port in addresses)}
    assert not public, f"listening beyond loopback: {public}"
    assert ("127.0.0.1", metrics_port) in [a for addresses in bound.values() for a in addresses]
    assert environ.get("RAY_AUTH_MODE") == "token"  # Ray's token authentication guards the gRPC and HTTP ports
    # the run's actors compete for the CPU at the driver's priority (cluster.worker_niceness), not Ray's 15
    assert any("Actor" in title for title, _pid in niceness), niceness
    assert set(niceness.values()) == {0}, niceness
    # the GCS keeps the events of the last cluster.task_events_kept tasks, not Ray's 100,000 (flat memory in a soak)
    assert gcs_config.get("task_events_max_num_task_in_gcs") == 1000, gcs_config


def _system_config(pid: int) -> dict:
    """The ``--config_list`` (base64 JSON) on a GCS's command line."""
    for arg in Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0"):
        if arg.startswith("--config_list="):
            return json.loads(base64.b64decode(arg.split("=", 1)[1] + "=="))
    return {}


def _title(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0].decode(errors="replace")
    except OSError:
        return "?"


def _niceness(pid: int) -> int | None:
    """Field 19 of /proc/PID/stat (after the parenthesised command name, which may hold spaces); None once gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return int(stat[stat.rindex(")") + 2:].split()[16])


def test_worker_niceness_is_validated() -> None:
    from actors.run_config import ClusterConfig
    from learner.config import ConfigError

    assert ClusterConfig().worker_niceness == 0
    for bad in (-1, 20):
        with pytest.raises(ConfigError, match="cluster.worker_niceness must lie in 0..19"):
            ClusterConfig(worker_niceness=bad)
    with pytest.raises(ConfigError, match="cluster.task_events_kept must be >= 1"):
        ClusterConfig(task_events_kept=0)


def test_loopback_addresses_are_recognised() -> None:
    from actors.cluster import _is_loopback

    assert [_is_loopback(a) for a in ("127.0.0.1:6380", "localhost:1", "[::1]:5")] == [True, True, True]
    assert not any(_is_loopback(a) for a in ("10.0.0.1:6379", "auto", "ray://head:10001", ""))
