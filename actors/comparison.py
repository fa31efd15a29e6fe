"""``sosmarl compare``: train and evaluate every (scenario, algorithm, seed) cell, one or several at a time.

Each cell is an ordinary training run (``actors.wiring.run_training``, the scenario's recipe from
configs/ when the project ships one, then the algorithm's settings) limited by a :class:`Budget` (env steps,
the usual unit of a MARL comparison and independent of the machine's load, and/or wall-clock minutes),
in ``OUT/runs/<cell>``; its final greedy evaluation (``limits.eval_episodes`` episodes, seeds disjoint
from training) and learning curve go to ``OUT/cells/<cell>.json``, written atomically once the run has
finished. A cell whose result exists is skipped, so a long comparison can be built over several
sittings; a cell interrupted before its result was written starts again from scratch. ``parallel`` cells
train at once, each in a thread that calls ``train`` (the CLI passes one that runs each cell in its own process,
sosmarl/commands/compare_cell.py, on a local cluster of its own or on the joined one).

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
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from actors.eval_seed import ABSOLUTE_EVAL_SEED
from actors.probe_types import ProbeConfig
from learner.checkpoint import atomic_write_bytes

BASELINE_SETTINGS = ["grouping.mode=none", "probe.num_workers=0"]
ALGO_SETTINGS: dict[str, list[str]] = {
    # The paper's method: learned grouping fed by the probe pool. Both are spelled out because a scenario's
    # recipe may choose otherwise (configs/close-1b2a-10.yaml trains with single grouping and no probe pool),
    # which would silently make the `sos` cell a copy of `sos-single`.
    "sos": ["algorithm=sos", "grouping.mode=auto", f"probe.num_workers={ProbeConfig().num_workers}"],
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


NO_STEP_LIMIT = 10**12
"""``limits.env_steps`` of a cell with a budget in minutes only."""


@dataclass(frozen=True)
class Budget:
    """How long each cell trains: whichever limit comes first."""

    env_steps: int = 0
    """Environment steps consumed by the learner (0 = no step limit)."""
    minutes: float = 0.0
    """Wall-clock minutes of training (0 = no time limit)."""

    def __post_init__(self) -> None:
        if self.env_steps < 0 or self.minutes < 0 or not (self.env_steps or self.minutes):
            raise ValueError("a budget needs --budget-steps > 0 or --budget-minutes > 0 (or both), none negative")

    def fraction_done(self, env_steps: int, elapsed_s: float) -> float:
        """How much of the budget a cell has used (the nearer limit)."""
        steps = env_steps / self.env_steps if self.env_steps else 0.0
        minutes = elapsed_s / (60.0 * self.minutes) if self.minutes else 0.0
        return min(1.0, max(steps, minutes))

    def describe(self) -> str:
        parts = ([f"{self.env_steps:,d} env steps"] if self.env_steps else []) + (
            [f"{self.minutes:g} min"] if self.minutes else [])
        return " or ".join(parts)


def cell_overrides(cell: Cell, budget: Budget, settings: Sequence[str] = ()) -> list[str]:
    """The run-config overrides of a cell (after the scenario's recipe): its algorithm, seed and budget."""
    return [f"scenario={cell.scenario}", f"seed={cell.seed}", *ALGO_SETTINGS[cell.algo],
            f"limits.minutes={budget.minutes}", f"limits.env_steps={budget.env_steps or NO_STEP_LIMIT}", *settings]


def result_path(out: Path, cell: Cell) -> Path:
    return out / "cells" / f"{cell.key}.json"


class ProgressLine:
    """``[cell 3/24] close-2b4a-30 mappo seed 1  elapsed 0:35  steps ...  ETA 0:21:00`` on stderr.

    The ETA assumes every cell costs what the finished ones cost on average (before the first one finishes:
    what the running cell projects from the share of its budget used), shared by ``parallel`` slots.
    """

    def __init__(self, total: int, budget: Budget, stream: Any = None, every_s: float = 10.0,
                 parallel: int = 1) -> None:
        self.total, self.budget, self.parallel = total, budget, parallel
        self.stream = stream or sys.stderr
        self.done_walls: list[float] = []  # wall seconds of the cells run in this sitting
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.every_s = every_s  # a log file (no terminal) gets a line at most this often per cell
        self._last: dict[int, float] = {}
        self._lock = threading.Lock()

    def eta(self, remaining_after: int, elapsed_in_cell: float, fraction_done: float = 0.0) -> float:
        if self.done_walls:
            per_cell = sum(self.done_walls) / len(self.done_walls)
        elif fraction_done > 0.02:
            per_cell = elapsed_in_cell / fraction_done + 30.0  # + evaluation and shutdown
        else:
            per_cell = 60.0 * self.budget.minutes + 30.0 if self.budget.minutes else float("nan")
        return max(0.0, per_cell - elapsed_in_cell) + remaining_after * per_cell / self.parallel

    def show(self, index: int, cell: Cell, elapsed: float, remaining_after: int, detail: str = "",
             fraction_done: float = 0.0) -> None:
        now = time.monotonic()
        with self._lock:
            if not self.tty and now - self._last.get(index, -1e9) < self.every_s:
                return
            self._last[index] = now
            line = (f"\r[cell {index}/{self.total}] {cell.scenario} {cell.algo} seed {cell.seed}  "
                    f"elapsed {_clock(elapsed)} ({fraction_done:4.0%} of {self.budget.describe()})  {detail}  "
                    f"ETA {_clock(self.eta(remaining_after, elapsed, fraction_done))}")
            print(line, end="" if self.tty and self.parallel == 1 else "\n", file=self.stream, flush=True)


def _clock(seconds: float) -> str:
    if seconds != seconds:  # NaN: nothing to estimate from yet
        return "?"
    s = int(max(0.0, seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


Train = Callable[[Cell, Path, Budget, Sequence[str], Callable[[Any], None], threading.Event], dict[str, Any]]
"""Trains one cell and returns its result record: (cell, out, budget, settings, on_progress, stop)."""


def train_cell(cell: Cell, out: Path, budget: Budget, settings: Sequence[str],
               on_progress: Callable[[Any], None], stop: threading.Event) -> dict[str, Any]:
    """Train one cell in ``OUT/runs/<cell>`` (Ray already initialised) and return its result record."""
    from actors.run_config import load_run_config, scenario_config
    from actors.run_dir import RunDirectory
    from actors.wiring import run_training

    config = load_run_config(scenario_config(cell.scenario), cell_overrides(cell, budget, settings))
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
    return {"scenario": cell.scenario, "algo": cell.algo, "seed": cell.seed, "budget": asdict(budget),
            "settings": list(settings), "env_steps": progress.env_steps, "updates": progress.updates,
            "wall_seconds": progress.wall_seconds, "eval": final.summary(), "episodes": episodes, "curve": curve,
            "evals": evals, "absolute": absolute_metric(run_dir, config), "run_dir": str(run_dir.root),
            "stopped": stop.is_set()}


ABSOLUTE_EPISODES_FACTOR = 10
"""The absolute metric re-evaluates the best policy with this many times the run's evaluation episodes."""


def absolute_metric(run_dir: Any, config: Any) -> dict[str, Any] | None:
    """The absolute metric of the MARL evaluation protocol (Colas et al. 2018, Gorsane et al. 2022): the
    run's best greedy evaluation's weights (``best_policy.safetensors``) re-evaluated with
    ``ABSOLUTE_EPISODES_FACTOR`` x ``limits.eval_episodes`` episodes on fresh seeds (None without a best)."""
    from actors.evaluation import evaluate_weights
    from actors.wiring import resolve_scenario

    if not run_dir.best_policy_path.is_file():
        return None
    result = evaluate_weights(run_dir.best_policy_path.read_bytes(), resolve_scenario(config), config.map_seed,
                              ABSOLUTE_EPISODES_FACTOR * config.limits.eval_episodes, ABSOLUTE_EVAL_SEED)
    return {**result.summary(), "best": run_dir.best_record()}


def run_comparison(
    cells: Sequence[Cell],
    out: Path,
    budget: Budget,
    settings: Sequence[str] = (),
    train: Train = train_cell,
    stop: threading.Event | None = None,
    stream: Any = None,
    parallel: int = 1,
) -> tuple[int, int]:
    """Train every cell without a stored result, ``parallel`` at a time; returns (trained now, skipped)."""
    if parallel < 1:
        raise ValueError(f"parallel must be >= 1, got {parallel}")
    stop = stop or threading.Event()
    todo = [c for c in cells if not result_path(out, c).is_file()]
    skipped = len(cells) - len(todo)
    line = ProgressLine(len(cells), budget, stream, parallel=parallel)
    if skipped:
        print(f"{skipped} of {len(cells)} cells already have results in {out / 'cells'}: skipped",
              file=line.stream)

    def one(i: int, cell: Cell) -> bool:
        index, left, started = skipped + i + 1, len(todo) - i - 1, time.monotonic()

        def report(p: Any) -> None:
            elapsed = time.monotonic() - started
            detail = f"steps {p.env_steps:,d} success {p.success_rate:4.0%}"
            line.show(index, cell, elapsed, left, detail, budget.fraction_done(p.env_steps, elapsed))

        line.show(index, cell, 0.0, left, "starting")
        record = train(cell, out, budget, settings, report, stop)
        if stop.is_set():  # an interrupted cell stores no result: it runs again next time
            return False
        line.done_walls.append(time.monotonic() - started)
        atomic_write_bytes(result_path(out, cell), json.dumps(record, indent=1).encode())
        return True

    trained = 0
    with ThreadPoolExecutor(max_workers=parallel, thread_name_prefix="cell") as pool:
        queue = list(enumerate(todo))
        running: set[Future[bool]] = set()
        while (queue or running) and not (stop.is_set() and not running):
            while queue and len(running) < parallel and not stop.is_set():
                running.add(pool.submit(one, *queue.pop(0)))
            finished, running = wait(running, return_when=FIRST_COMPLETED)
            for future in finished:
                try:
                    trained += future.result()
                except BaseException:  # a cell that failed ends the comparison: stop the others, then raise
                    stop.set()
                    raise
    print(file=line.stream)
    return trained, skipped
