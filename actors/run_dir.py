"""The run directory: everything a run leaves behind, written so a crash never corrupts it.

    RUN_DIR/config.yaml          the full RunConfig of the run (resume reads it)
    RUN_DIR/checkpoints/         ckpt_<updates>.pt, atomic, weights-only loadable
    RUN_DIR/policy.safetensors   newest policy weights (render, evaluation, policy server)
    RUN_DIR/best_policy.safetensors  the weights of the best greedy evaluation so far, and
    RUN_DIR/best.json            that evaluation's record (the absolute metric of ``sosmarl compare``)
    RUN_DIR/metrics.jsonl        one line per learner update (progress figures, losses)
    RUN_DIR/eval.jsonl           one line per greedy evaluation
    RUN_DIR/metrics.prom         final Prometheus exposition of the run's metrics
    RUN_DIR/tensorboard/         TensorBoard event files (``actors.tensorboard_log``; ``limits.tensorboard``)
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from actors.run_config import RunConfig, load_run_config, run_config_dict
from learner.checkpoint import atomic_write_bytes
from learner.config import ConfigError

if TYPE_CHECKING:  # evaluation pulls in the policy and torch; the run directory is read before them
    from actors.evaluation import EvalResult


@dataclass(frozen=True)
class RunDirectory:
    """Paths of one run and the writers of its files."""

    root: Path

    @property
    def checkpoints(self) -> Path:
        return self.root / "checkpoints"

    @property
    def config_path(self) -> Path:
        return self.root / "config.yaml"

    @property
    def tensorboard(self) -> Path:
        return self.root / "tensorboard"

    @property
    def policy_path(self) -> Path:
        return self.root / "policy.safetensors"

    def create(self, config: RunConfig) -> None:
        self.checkpoints.mkdir(parents=True, exist_ok=True)
        text = yaml.safe_dump(run_config_dict(config), sort_keys=False)
        atomic_write_bytes(self.config_path, text.encode())

    def load_config(self, overrides: list[str] | tuple[str, ...] = ()) -> RunConfig:
        if not self.config_path.is_file():
            raise ConfigError(f"{str(self.root)!r} is not a run directory (no config.yaml)")
        return load_run_config(self.config_path, overrides)

    def append_metrics(self, record: dict[str, Any]) -> None:
        _append_line(self.root / "metrics.jsonl", record)

    def append_eval(self, result: EvalResult, env_steps: int, wall_seconds: float) -> dict[str, Any]:
        """Log one evaluation; returns the record (the run store gets the same)."""
        record = {**result.summary(), "env_steps": env_steps, "wall_seconds": wall_seconds}
        _append_line(self.root / "eval.jsonl", record)
        return record

    def write_policy(self, weights: bytes) -> None:
        atomic_write_bytes(self.policy_path, weights)

    @property
    def best_policy_path(self) -> Path:
        return self.root / "best_policy.safetensors"

    def best_record(self) -> dict[str, Any] | None:
        """The record of the best evaluation so far (None before the first one)."""
        path = self.root / "best.json"
        return json.loads(path.read_text()) if path.is_file() else None

    def write_best(self, weights: bytes, record: dict[str, Any]) -> None:
        """Keep ``weights`` as the best policy and ``record`` as its evaluation (the policy first: a crash
        between the two leaves a record that undersells the file, never one that names weights not there)."""
        atomic_write_bytes(self.best_policy_path, weights)
        atomic_write_bytes(self.root / "best.json", json.dumps(record, default=float, sort_keys=True).encode())

    def write_metrics(self, exposition: bytes) -> None:
        atomic_write_bytes(self.root / "metrics.prom", exposition)

    def drop_records_after(self, updates: int, env_steps: int) -> None:
        """Keep only the metrics records up to ``updates`` and the evaluations up to ``env_steps``
        (a resume from a checkpoint taken there); each file is rewritten atomically."""
        for name, key, last in (("metrics.jsonl", "updates", updates), ("eval.jsonl", "env_steps", env_steps)):
            path = self.root / name
            if not path.is_file():
                continue
            kept = [r for r in self.read_jsonl(name) if int(r.get(key, 0)) <= last]
            text = "".join(json.dumps(r, default=float, sort_keys=True) + "\n" for r in kept)
            atomic_write_bytes(path, text.encode())

    def curriculum_radius_at(self, updates: int) -> int | None:
        """The start-curriculum radius the run logged at its last update up to ``updates`` (-1: the curriculum
        had ended), or None when it logged none."""
        radii = [int(r["curriculum_radius"]) for r in self.read_jsonl("metrics.jsonl")
                 if "curriculum_radius" in r and int(r.get("updates", 0)) <= updates]
        return radii[-1] if radii else None

    def read_jsonl(self, name: str) -> list[dict[str, Any]]:
        path = self.root / name
        if not path.is_file():
            return []
        # A crash can leave a torn last line: keep every complete record.
        records = []
        for line in path.read_text().splitlines():
            try:
                records.append(json.loads(line))
            except ValueError:
                continue
        return records


def _append_line(path: Path, record: dict[str, Any]) -> None:
    with path.open("a") as fh:
        fh.write(json.dumps(record, default=float, sort_keys=True) + "\n")
