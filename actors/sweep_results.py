"""A sweep's results: one row per trial, sorted by the final metric, as a table, CSV, JSON and the best config.

The rows come from Tune's result grid (:func:`rows_from_grid`): each trial's last reported evaluation (the
final one of a trial that trained its whole budget, the one ASHA stopped it at otherwise), its best, and the
values it was given. The best trial's run config, read back from its run directory, is written as a YAML
file that ``sosmarl train --config`` takes (:func:`write_best_config`).

A sweep whose space has a ``seed`` dimension repeats each config on several training seeds; one trial is then
one draw of a chaotic run, and the configs are ranked by their mean final metric over the seeds instead
(:func:`config_rows`: mean, min, max, the seeds and how many reported), printed and written as
``by_config.csv``; the best config is the best mean's (the run config of its best seed).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import yaml

from actors.run_config import run_config_dict
from actors.run_dir import RunDirectory
from actors.sweep import METRICS, SEED_KEY, SweepSpec
from learner.checkpoint import atomic_write_bytes

RESULTS_CSV, RESULTS_JSON, BEST_CONFIG = "results.csv", "results.json", "best_config.yaml"
BY_CONFIG_CSV = "by_config.csv"


@dataclass(frozen=True)
class Row:
    """One trial of a sweep."""

    trial: str
    status: str
    """``finished`` (trained its budget), ``stopped`` (by ASHA, or in an interrupted sweep), ``unevaluated`` (no
    evaluation reported yet: not started, or interrupted before its first), ``error``."""
    env_steps: int
    final: float | None
    """The metric of its last reported evaluation (None: it reported none)."""
    best: float | None
    """The best value of the metric over its reported evaluations."""
    params: dict[str, Any]
    metrics: dict[str, float] = field(default_factory=dict)
    """Every metric of the last reported evaluation."""
    run_dir: str = ""
    error: str = ""


def _number(value: Any) -> float | None:
    return None if value is None or (isinstance(value, float) and math.isnan(value)) else float(value)


def rows_from_grid(grid: Any, spec: SweepSpec) -> list[Row]:
    """The rows of a Tune ``ResultGrid`` (``Tuner.fit()``), sorted."""
    rows = []
    for result in grid:
        metrics = dict(result.metrics or {})
        history = result.metrics_dataframe
        values = ([] if history is None or spec.metric not in history else
                  [v for v in (_number(x) for x in history[spec.metric].tolist()) if v is not None])
        steps, final = int(metrics.get("env_steps") or 0), _number(metrics.get(spec.metric))
        status = ("error" if result.error is not None else "unevaluated" if final is None
                  else "finished" if steps >= spec.budget_steps else "stopped")
        rows.append(Row(
            trial=str(metrics.get("trial_id") or Path(result.path).name), status=status, env_steps=steps,
            final=final, best=(max if spec.mode == "max" else min)(values, default=None),
            params={key: (result.config or {}).get(key) for key in spec.keys},
            metrics={key: float(metrics[key]) for key in METRICS if _number(metrics.get(key)) is not None},
            run_dir=str(metrics.get("run_dir", "")),
            error="" if result.error is None else " ".join(str(result.error).split())[:300],
        ))
    return sort_rows(rows, spec.mode)


def sort_rows(rows: Sequence[Row], mode: str) -> list[Row]:
    """Best final metric first (ties: the better best, then more env steps); trials without a metric last."""
    sign = -1.0 if mode == "max" else 1.0

    def key(row: Row) -> tuple[bool, float, float, int, str]:
        return (row.final is None, sign * (row.final or 0.0), sign * (row.best or 0.0), -row.env_steps, row.trial)

    return sorted(rows, key=key)


@dataclass(frozen=True)
class ConfigRow:
    """One config of a seeded sweep: its trials on every seed of the ``seed`` dimension."""

    params: dict[str, Any]
    """The values of the non-seed dimensions."""
    finals: dict[int, float | None]
    """Seed -> that trial's final metric (None: it reported none)."""
    trials: tuple[Row, ...]

    @property
    def reported(self) -> list[float]:
        return [v for v in self.finals.values() if v is not None]

    @property
    def mean(self) -> float | None:
        values = self.reported
        return sum(values) / len(values) if values else None


def config_rows(rows: Sequence[Row], spec: SweepSpec) -> list[ConfigRow]:
    """The trials of a seeded sweep grouped by their non-seed values, best mean final metric first (configs
    with fewer reporting seeds after those with more at equal mean; none reporting: last)."""
    others = [k for k in spec.keys if k != SEED_KEY]
    groups: dict[str, list[Row]] = {}
    for row in rows:
        groups.setdefault(json.dumps([row.params.get(k) for k in others], default=str), []).append(row)
    configs = [ConfigRow(params={k: members[0].params.get(k) for k in others},
                         finals={int(r.params[SEED_KEY]): r.final for r in members},
                         trials=tuple(members)) for members in groups.values()]
    sign = -1.0 if spec.mode == "max" else 1.0
    return sorted(configs, key=lambda c: (c.mean is None, sign * (c.mean or 0.0), -len(c.reported),
                                          json.dumps(c.params, default=str)))


def config_table_lines(configs: Sequence[ConfigRow], spec: SweepSpec) -> list[str]:
    """The configs of a seeded sweep as aligned text columns, best mean first."""
    others = [k for k in spec.keys if k != SEED_KEY]
    seeds = sorted({s for c in configs for s in c.finals})
    header = ["rank", f"mean_{spec.metric}", "min", "max", "seeds", *others, *(f"seed {s}" for s in seeds)]
    body = []
    for i, c in enumerate(configs):
        values = c.reported
        body.append([str(i + 1), _cell(c.mean), _cell(min(values, default=None)), _cell(max(values, default=None)),
                     f"{len(values)}/{len(c.finals)}", *(_cell(c.params.get(k)) for k in others),
                     *(_cell(c.finals.get(s)) for s in seeds)])
    return _aligned(header, body)


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def table_lines(rows: Sequence[Row], spec: SweepSpec) -> list[str]:
    """The results as aligned text columns, best first."""
    header = ["rank", "trial", "status", "env_steps", spec.metric, f"best_{spec.metric}", *spec.keys]
    body = [[str(i + 1), r.trial, r.status, str(r.env_steps), _cell(r.final), _cell(r.best),
             *(_cell(r.params.get(k)) for k in spec.keys)] for i, r in enumerate(rows)]
    return _aligned(header, body)


def _aligned(header: list[str], body: list[list[str]]) -> list[str]:
    """Text columns, each as wide as its widest cell, two spaces apart."""
    widths = [max(len(line[c]) for line in [header, *body]) for c in range(len(header))]
    return ["  ".join(text.ljust(w) for text, w in zip(line, widths)).rstrip() for line in [header, *body]]


def write_results(out: Path, rows: Sequence[Row], spec: SweepSpec) -> list[Path]:
    """``OUT/results.csv`` and ``OUT/results.json``, best first."""
    others = [m for m in METRICS if m != spec.metric]  # the other numbers of the last reported evaluation
    columns = ["rank", "trial", "status", "env_steps", spec.metric, f"best_{spec.metric}", *others, *spec.keys,
               "run_dir", "error"]
    csv_path = out / RESULTS_CSV
    with csv_path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(columns)
        for i, r in enumerate(rows):
            writer.writerow([i + 1, r.trial, r.status, r.env_steps, r.final, r.best,
                             *(r.metrics.get(m) for m in others), *(json.dumps(r.params.get(k)) for k in spec.keys),
                             r.run_dir, r.error])
    json_path = out / RESULTS_JSON
    data: dict[str, Any] = {"metric": spec.metric, "mode": spec.mode, "budget_steps": spec.budget_steps,
                            "trials": [{"rank": i + 1, **asdict(r)} for i, r in enumerate(rows)]}
    paths = [csv_path, json_path]
    if spec.seeded:
        configs = config_rows(rows, spec)
        data["configs"] = [{"rank": i + 1, "params": c.params, f"mean_{spec.metric}": c.mean,
                            "finals": {str(s): v for s, v in c.finals.items()}} for i, c in enumerate(configs)]
        by_config = out / BY_CONFIG_CSV
        with by_config.open("w", newline="") as handle:
            writer = csv.writer(handle)
            others = [k for k in spec.keys if k != SEED_KEY]
            writer.writerow(["rank", f"mean_{spec.metric}", "seeds_reported", *others, "finals"])
            for i, c in enumerate(configs):
                writer.writerow([i + 1, c.mean, len(c.reported), *(json.dumps(c.params.get(k)) for k in others),
                                 json.dumps({str(s): v for s, v in c.finals.items()})])
        paths.append(by_config)
    atomic_write_bytes(json_path, (json.dumps(data, indent=1, default=str) + "\n").encode())
    return paths


def write_best_config(out: Path, rows: Sequence[Row], spec: SweepSpec) -> Path | None:
    """The best trial's run config as ``OUT/best_config.yaml`` for ``sosmarl train --config`` (None: no trial
    reported an evaluation). The cluster address is left out: a train run chooses its own."""
    if spec.seeded:  # the best mean's config, with the run config of its best seed
        configs = config_rows(rows, spec)
        rows = sort_rows(configs[0].trials, spec.mode) if configs else []
    best = next((r for r in rows if r.final is not None and r.run_dir), None)
    if best is None:
        return None
    data = run_config_dict(RunDirectory(Path(best.run_dir)).load_config())
    data["cluster"]["address"] = ""
    header = (f"# The best trial of a sweep ({best.trial}: {spec.metric} {best.final:.4g} at {best.env_steps} env "
              f"steps, run directory {best.run_dir}).\n# Train it: sosmarl train --config {out / BEST_CONFIG} "
              "[--steps N]\n")
    path = out / BEST_CONFIG
    atomic_write_bytes(path, (header + yaml.safe_dump(data, sort_keys=False)).encode())
    return path
