"""One cell of ``sosmarl compare`` in a process of its own, so that several cells train at once.

The parent (``sosmarl compare --parallel K``) calls :func:`train_cell_in_process_of_its_own` from each of
its K threads. That starts ``python -m sosmarl.commands.compare_cell`` with the cell, the budget and the
settings as JSON; the child starts its own local Ray cluster or joins ``cluster.address`` (any ``--set``),
trains the cell with :func:`actors.comparison.train_cell`, prints one JSON line of progress per report on
stdout and writes its result record to ``OUT/runs/<cell>/cell_result.json``, which the parent returns (and
stores as the cell's result, atomically, as for an in-process cell). Its stderr goes to
``OUT/logs/<cell>.log``. SIGTERM or SIGINT to the child ends the cell as ``sosmarl train`` ends (final
checkpoint) and writes no result; the parent sends SIGTERM to its children when it is itself stopped.

Separate processes rather than threads in one driver: a run installs signal handlers (main thread only),
serves its own metrics, and owns the Ray session of its process.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
from collections.abc import Callable, Sequence
from dataclasses import asdict
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from actors.comparison import Budget, Cell

RESULT_NAME = "cell_result.json"
STOP_GRACE_SECONDS = 120.0
"""How long a stopped child may take to write its final checkpoint before it is killed."""


class CellFailed(RuntimeError):
    """A cell's process exited without a result (its log says why)."""


def train_cell_in_process_of_its_own(cell: Cell, out: Path, budget: Budget, settings: Sequence[str],
                                     on_progress: Callable[[Any], None], stop: threading.Event) -> dict[str, Any]:
    """:data:`actors.comparison.Train` that runs the cell in a child process (module docstring)."""
    log_path = out / "logs" / f"{cell.key}.log"
    log_path.parent.mkdir(parents=True, exist_ok=True)
    request = {"cell": [cell.scenario, cell.algo, cell.seed], "out": str(out), "budget": asdict(budget),
               "settings": list(settings)}
    with log_path.open("w") as log:  # the child runs in this directory: relative paths mean the same there
        child = subprocess.Popen([sys.executable, "-m", "sosmarl.commands.compare_cell", json.dumps(request)],
                                 stdout=subprocess.PIPE, stderr=log, text=True)
        watcher = threading.Thread(target=_stop_when_set, args=(child, stop), daemon=True)
        watcher.start()
        assert child.stdout is not None
        for text in child.stdout:
            try:
                on_progress(SimpleNamespace(**json.loads(text)))
            except (ValueError, TypeError):  # a stray print of a library: not a progress line
                continue
        code = child.wait()
    if stop.is_set():
        return {}  # the caller stores nothing for a stopped cell
    result = out / "runs" / cell.key / RESULT_NAME
    if code != 0 or not result.is_file():
        raise CellFailed(f"cell {cell.key} exited with code {code} and no result: see {log_path}")
    return json.loads(result.read_text())


def _stop_when_set(child: subprocess.Popen[str], stop: threading.Event) -> None:
    while child.poll() is None:
        if stop.wait(1.0):
            child.send_signal(signal.SIGTERM)
            try:
                child.wait(STOP_GRACE_SECONDS)
            except subprocess.TimeoutExpired:
                child.kill()
            return


def main(argv: Sequence[str]) -> int:
    from actors.cluster import start_ray, stop_ray
    from actors.comparison import train_cell
    from actors.run_config import load_run_config
    from learner.checkpoint import atomic_write_bytes

    request = json.loads(argv[0])
    cell, out = Cell(*request["cell"]), Path(request["out"])
    budget, settings = Budget(**request["budget"]), request["settings"]
    stop = threading.Event()
    start_ray(load_run_config(None, settings).cluster)
    for sig in (signal.SIGINT, signal.SIGTERM):  # after ray.init, which installs its own SIGTERM handler
        signal.signal(sig, lambda *_: stop.set())

    def report(progress: Any) -> None:
        print(json.dumps({"env_steps": progress.env_steps, "success_rate": progress.success_rate}), flush=True)

    try:
        record = train_cell(cell, out, budget, settings, report, stop)
    finally:
        stop_ray()
    if stop.is_set():
        return 143
    atomic_write_bytes(out / "runs" / cell.key / RESULT_NAME, json.dumps(record).encode())
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
