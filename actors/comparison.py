"""``sosmarl compare``: train and evaluate every (scenario, algorithm, seed) cell, one after another.

Each cell is an ordinary training run (``actors.wiring.run_training``, the scenario's recipe from
configs/ when the project ships one, then the algorithm's settings) limited by a wall-clock budget,
in ``OUT/runs/<cell>``; its final greedy evaluation (``limits.eval_episodes`` episodes, seeds disjoint
from training) and learning curve go to ``OUT/cells/<cell>.json``, written atomically once the run has
finished. A cell whose result exists is skipped, so a long comparison can be built over several
sittings; a cell interrupted before its result was written starts again from scratch.

The SOS-MARL grouping ablations (``sos-single``, ``sos-random``, ``sos-none``: grouping.mode single,
random, none) join every comparison that names ``sos``, unless ``ablations=False``.
"""

from __future__ import annotations

import json
import shutil
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from learner.checkpoint import atomic_write_bytes

BASELINE_SETTINGS = ["grouping.mode=none", "probe.num_workers=0"]
ALGO_SETTINGS: dict[str, list[str]] = {
    "sos": ["algorithm=sos"],
    # The ablations use no learned scores (single: one group; random: random scores; none: no groups),
    # so they run without the probe pool that labels them.
    "sos-single": ["algorithm=sos", "grouping.mode=single", "probe.num_workers=0"],
    "sos-random": ["algorithm=sos", "grouping.mode=random", "probe.num_workers=0"],
    "sos-none": ["algorithm=sos", *BASELINE_SETTINGS],
    "mappo": ["algorithm=mappo", *BASELINE_SETTINGS],
    "ippo": ["algorithm=ippo", *BASELINE_SETTINGS],
    "qmix": ["algorithm=qmix", *BASELINE_SETTINGS],
    "vdn": ["algorithm=vdn", *BASELINE_SETTINGS],
}
"""Comparison algorithm name -> run-config overrides."""
ABLATIONS = ("sos-single", "sos-random", "sos-none")


@dataclass(frozen=True)
class Cell:
    """One training run of the comparison."""

    scenario: str
    algo: str
    seed: int

    @property
    def key(self) -> str:
        return f"{self.scenario}__{self.algo}__seed{self.seed}"


def expand_algos(algos: Sequence[str], ablations: bool = True) -> list[str]:
    """The algorithms of a comparison: ``algos`` in order, each SOS ablation right after ``sos``."""
    unknown = [a for a in algos if a not in ALGO_SETTINGS]
    if unknown:
        raise ValueError(f"unknown algorithm {unknown[0]!r}: choose from {', '.join(ALGO_SETTINGS)}")
    out: list[str] = []
    for algo in algos:
        extra = ABLATIONS if (algo == "sos" and ablations) else ()
        out += [a for a in (algo, *extra) if a not in out]
    return out


def plan(scenarios: Sequence[str], algos: Sequence[str], seeds: int) -> list[Cell]:
    """Every cell, scenario-major (a scenario's table column fills first), then seed, then algorithm."""
    return [Cell(s, a, k) for s in scenarios for k in range(seeds) for a in algos]


def cell_overrides(cell: Cell, budget_minutes: float, settings: Sequence[str] = ()) -> list[str]:
    """The run-config overrides of a cell (after the scenario's recipe): its algorithm, seed and budget."""
    return [f"scenario={cell.scenario}", f"seed={cell.seed}", *ALGO_SETTINGS[cell.algo],
            f"limits.minutes={budget_minutes}", "limits.env_steps=1000000000000", *settings]


def result_path(out: Path, cell: Cell) -> Path:
    return out / "cells" / f"{cell.key}.json"


class ProgressLine:
    """``[cell 3/24] close-2b4a-30 mappo seed 1  0:35/1:00  steps ...  ETA 0:21:00`` on stderr."""

    def __init__(self, total: int, budget_s: float, stream: Any = None, every_s: float = 10.0) -> None:
        self.total, self.budget_s = total, budget_s
        self.stream = stream or sys.stderr
        self.done_walls: list[float] = []  # wall seconds of the cells run in this sitting
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.every_s = every_s  # a log file (no terminal) gets a line at most this often per cell
        self._last: tuple[int, float] = (-1, 0.0)

    def eta(self, remaining_after: int, elapsed_in_cell: float) -> float:
        per_cell = sum(self.done_walls) / len(self.done_walls) if self.done_walls else self.budget_s + 30.0
        return max(0.0, per_cell - elapsed_in_cell) + remaining_after * per_cell

    def show(self, index: int, cell: Cell, elapsed: float, remaining_after: int, detail: str = "") -> None:
        now = time.monotonic()
        if not self.tty and self._last[0] == index and now - self._last[1] < self.every_s:
            return
        self._last = (index, now)
        line = (f"\r[cell {index}/{self.total}] {cell.scenario} {cell.algo} seed {cell.seed}  "
                f"elapsed {_clock(elapsed)} (budget {_clock(self.budget_s)} + start-up and evaluation)  {detail}  "
                f"ETA {_clock(self.eta(remaining_after, elapsed))}")
        print(line, end="" if self.tty else "\n", file=self.stream, flush=True)


def _clock(seconds: float) -> str:
    s = int(max(0.0, seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def train_cell(cell: Cell, out: Path, budget_minutes: float, settings: Sequence[str],
               on_progress: Callable[[Any], None], stop: threading.Event) -> dict[str, Any]:
    """Train one cell in ``OUT/runs/<cell>`` (Ray already initialised) and return its result record."""
    from actors.run_config import load_run_config
    from actors.run_dir import RunDirectory
    from actors.wiring import run_training
    from sosmarl.commands.train_cmd import scenario_config

    config = load_run_config(scenario_config(cell.scenario), cell_overrides(cell, budget_minutes, settings))
    run_dir = RunDirectory(out / "runs" / cell.key)
    if run_dir.root.exists():  # interrupted before its result was written: start the cell again
        shutil.rmtree(run_dir.root)
    run_dir.create(config)
    progress = run_training(config, run_dir, on_progress=on_progress, stop=stop)
    curve = [(r["env_steps"], r["success_rate"], r["reach_rate"], r["wall_seconds"])
             for r in run_dir.read_jsonl("metrics.jsonl")]
    evals = [{k: r.get(k) for k in ("env_steps", "wall_seconds", "success_rate", "reach_rate")}
             for r in run_dir.read_jsonl("eval.jsonl")]
    final = progress.last_eval
    assert final is not None
    episodes = {} if final.length is None or final.success is None else {
        "length": final.length.tolist(), "success": final.success.tolist()}  # per fixed evaluation start
    return {"scenario": cell.scenario, "algo": cell.algo, "seed": cell.seed, "budget_minutes": budget_minutes,
            "settings": list(settings), "env_steps": progress.env_steps, "updates": progress.updates,
            "wall_seconds": progress.wall_seconds, "eval": final.summary(), "episodes": episodes, "curve": curve,
            "evals": evals, "run_dir": str(run_dir.root), "stopped": stop.is_set()}


def run_comparison(
    cells: Sequence[Cell],
    out: Path,
    budget_minutes: float,
    settings: Sequence[str] = (),
    train: Callable[..., dict[str, Any]] = train_cell,
    stop: threading.Event | None = None,
    stream: Any = None,
) -> tuple[int, int]:
    """Train every cell without a stored result; returns (cells trained now, cells skipped)."""
    stop = stop or threading.Event()
    todo = [c for c in cells if not result_path(out, c).is_file()]
    skipped = len(cells) - len(todo)
    line = ProgressLine(len(cells), 60.0 * budget_minutes, stream)
    if skipped:
        print(f"{skipped} of {len(cells)} cells already have results in {out / 'cells'}: skipped",
              file=line.stream)
    trained = 0
    for i, cell in enumerate(todo):
        if stop.is_set():
            break
        index = skipped + i + 1
        started = time.monotonic()

        def report(p: Any, cell: Cell = cell, index: int = index, left: int = len(todo) - i - 1) -> None:
            detail = f"steps {p.env_steps:,d} success {p.success_rate:4.0%}"
            line.show(index, cell, time.monotonic() - started, left, detail)

        line.show(index, cell, 0.0, len(todo) - i - 1, "starting")
        record = train(cell, out, budget_minutes, settings, report, stop)
        if stop.is_set():  # an interrupted cell stores no result: it runs again next time
            break
        line.done_walls.append(time.monotonic() - started)
        atomic_write_bytes(result_path(out, cell), json.dumps(record, indent=1).encode())
        trained += 1
    print(file=line.stream)
    return trained, skipped
