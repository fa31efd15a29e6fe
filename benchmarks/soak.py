"""Soak benchmark (not CI): a long local training run that records the memory of every process and of the object store.

Runs the real service (``actors.wiring.run_training``, local Ray cluster) for ``--minutes`` and, every
``--sample-seconds``, records the resident set size of the driver and of every Ray process of the session
(actors by their ``ray::Class`` process title, plus raylet, GCS and the dashboard processes) read from
``/proc`` (Linux), and the object store's use (``ray memory --stats-only``). At the end it compares, for
each process role, the RSS after the warm-up (the first ``--warmup-minutes``) with the last sample, and the
same for the object store; a growth above ``--tolerance`` (10%) is reported as a leak and makes the exit
status 1.

Usage::

    python benchmarks/soak.py --minutes 30 --out docs/figures/soak.json
    python benchmarks/soak.py --minutes 2 --warmup-minutes 0.5 --sample-seconds 10   # a quick look

It counts every Ray process on the machine (by process title), so run it with no other Ray cluster up.
Memory is not a timing: a busy machine slows the run but does not change what it holds, so this runs beside
other work (its env-step count is what the machine allowed and is printed, not a claim).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import threading
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from actors.cluster import start_ray, stop_ray  # noqa: E402
from actors.run_config import load_run_config  # noqa: E402
from actors.run_dir import RunDirectory  # noqa: E402
from actors.wiring import Progress, run_training  # noqa: E402
from benchmarks.bench_service import object_store_mib  # noqa: E402

PAGE = os.sysconf("SC_PAGE_SIZE")
# Ray's own daemons, matched on their command line; actors and workers carry a ``ray::`` process title.
_DAEMONS = ("raylet", "gcs_server", "dashboard.py", "agent.py", "log_monitor.py", "monitor.py")


@dataclass(frozen=True)
class Sample:
    """One reading of the whole run's memory."""

    seconds: float
    """Wall time since the run started."""
    env_steps: int
    """Environment steps learned from so far."""
    rss_mib: dict[str, float]
    """Resident set size by process role (several processes of one role are summed)."""
    object_store_mib: float
    """Plasma memory in use."""
    object_store_objects: int
    """Objects in the object store."""


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
    except OSError:
        return ""


def _rss_mib(pid: int) -> float:
    try:
        return int(Path(f"/proc/{pid}/statm").read_text().split()[1]) * PAGE / 2**20
    except (OSError, IndexError, ValueError):
        return 0.0


def _role(cmdline: str) -> str | None:
    """The role of a process of this Ray session, or None for an unrelated process."""
    if cmdline.startswith("ray::"):
        # ray::RolloutActor.rollout -> RolloutActor; idle pooled workers are ray::IDLE
        return cmdline.split()[0][5:].split(".")[0]
    for daemon in _DAEMONS:
        if daemon in cmdline and "ray" in cmdline:
            return daemon.removesuffix(".py")
    return None


def process_memory(driver_pid: int) -> dict[str, float]:
    """RSS in MiB by role: the driver and every Ray process on this machine (Linux /proc)."""
    out: dict[str, float] = defaultdict(float)
    out["driver"] = _rss_mib(driver_pid)
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == driver_pid:
            continue
        role = _role(_cmdline(int(entry.name)))
        if role is not None:
            out[role] += _rss_mib(int(entry.name))
    return dict(out)


def growth(samples: list[Sample], warmup_seconds: float) -> dict[str, float]:
    """Relative growth, by role and for the object store, from the first sample after the warm-up to the last."""
    steady = [s for s in samples if s.seconds >= warmup_seconds]
    if len(steady) < 2:
        return {}
    first, last = steady[0], steady[-1]
    out = {role: last.rss_mib.get(role, 0.0) / mib - 1.0 for role, mib in first.rss_mib.items() if mib > 1.0}
    if first.object_store_mib > 0:
        out["object_store"] = last.object_store_mib / first.object_store_mib - 1.0
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="close-1b2a-10")
    parser.add_argument("--config", type=Path, default=Path("configs/close-1b2a-10.yaml"))
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--warmup-minutes", type=float, default=5.0)
    parser.add_argument("--sample-seconds", type=float, default=60.0)
    parser.add_argument("--tolerance", type=float, default=0.10, help="largest growth after the warm-up")
    parser.add_argument("--set", action="append", default=[], dest="settings", metavar="KEY=VALUE")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    config = load_run_config(args.config, [f"scenario={args.scenario}", "limits.env_steps=1000000000000",
                                           f"limits.minutes={args.minutes}", *args.settings])
    samples: list[Sample] = []
    start = time.monotonic()
    stop = threading.Event()

    def watch(progress: Progress) -> None:
        now = time.monotonic() - start
        if samples and now - samples[-1].seconds < args.sample_seconds:
            return
        mib, objects = object_store_mib()
        sample = Sample(now, progress.env_steps, process_memory(os.getpid()), mib, objects)
        samples.append(sample)
        roles = ", ".join(f"{role} {rss:.0f}" for role, rss in sorted(sample.rss_mib.items()))
        print(f"{now:7.0f} s  {progress.env_steps:9d} env steps  object store {mib:.0f} MiB / {objects} objects  "
              f"RSS MiB: {roles}", flush=True)

    start_ray(config.cluster)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            run_dir = RunDirectory(Path(tmp) / "soak")
            run_dir.create(config)
            run_training(config, run_dir, on_progress=watch, stop=stop)
    finally:
        stop_ray()
    grew = growth(samples, args.warmup_minutes * 60)
    leaks = {k: v for k, v in grew.items() if v > args.tolerance}
    print("growth after the warm-up: " + ", ".join(f"{k} {v:+.1%}" for k, v in sorted(grew.items())))
    print("flat (all within tolerance)" if not leaks else f"GROWTH above {args.tolerance:.0%}: {sorted(leaks)}")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({
            "machine": f"{platform.machine()} {os.cpu_count()} CPUs", "scenario": args.scenario,
            "minutes": args.minutes, "warmup_minutes": args.warmup_minutes, "growth": grew,
            "samples": [s.__dict__ for s in samples],
        }, indent=2))
    return 1 if leaks else 0


if __name__ == "__main__":
    sys.exit(main())
