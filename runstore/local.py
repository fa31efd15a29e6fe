"""The embedded run store: plain files under the runs folder, no server (the default).

    ROOT/<run_id>/runstore/run.json            the registry record
    ROOT/<run_id>/runstore/heartbeats.json     worker -> Unix time of its newest heartbeat
    ROOT/<run_id>/runstore/policy.safetensors  the newest published policy, and policy.json its version
    ROOT/<run_id>/runstore/evals.jsonl         one line per evaluation, in env-step order
    ROOT/<run_id>/runstore/progress.jsonl      one line per learner update (trimmed to the newest records)

As in the Redis store, a record appended at a score s (``updates`` of a progress record, ``env_steps`` of an
evaluation) first drops the records scored above s, and a progress record also the one at s: a run resumed
from a checkpoint logs again from that checkpoint's update, and what its crashed predecessor logged past the
checkpoint must not stay behind as a repeat of those updates. (Evaluations keep an equal score: the final
evaluation may share its env steps with a periodic one.)

ROOT is the runs folder (``runs/``, or the parent of ``--run-dir``), so the record of a run sits in its own
run directory. Every whole-file write is atomic (temp file + rename); appends are single ``write`` calls, so
a reader sees complete records (a torn last line after a crash is skipped). One driver writes a run;
any number of processes read it.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from common.atomic import atomic_write_bytes
from runstore.base import PublishedPolicy, RunRecord, RunStatus, RunStore

POLL_SECONDS = 0.2
"""How often ``wait_for_policy`` looks at the policy file (files have no notifications)."""


class LocalRunStore(RunStore):
    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.description = f"local run store {self.root}"
        self._lines: dict[Path, int] = {}
        """Records in each scored file this store appended to (read once, then counted)."""
        self._top: dict[Path, float] = {}
        """The highest score in each such file: an append at or above it needs no rewrite."""

    def _dir(self, run_id: str) -> Path:
        if not run_id or "/" in run_id or run_id.startswith("."):
            raise ValueError(f"not a run id: {run_id!r}")
        return self.root / run_id / "runstore"

    def _write_json(self, path: Path, data: Any) -> None:
        atomic_write_bytes(path, json.dumps(data, default=float, sort_keys=True).encode())

    def _read_json(self, path: Path) -> Any:
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError):
            return None

    # -- writes --
    def put_run(self, record: RunRecord) -> None:
        self._write_json(self._dir(record.run_id) / "run.json", record.to_json())

    def update_run(self, run_id: str, status: RunStatus | None = None, stopped_at: float | None = None,
                   summary: dict[str, Any] | None = None) -> None:
        record = self.run(run_id)
        if record is not None:
            self.put_run(record.with_changes(status, stopped_at, summary))

    def heartbeat(self, run_id: str, worker: str, at: float) -> None:
        path = self._dir(run_id) / "heartbeats.json"
        beats = self._read_json(path) or {}
        beats[worker] = at
        self._write_json(path, beats)

    def publish_policy(self, run_id: str, version: int, data: bytes, at: float) -> None:
        if version <= self.policy_version(run_id):
            return
        folder = self._dir(run_id)
        atomic_write_bytes(folder / "policy.safetensors", data)
        # The version file goes last: a reader that sees the new version finds its bytes in place.
        self._write_json(folder / "policy.json", {"version": int(version), "published_at": at, "size": len(data)})

    def add_eval(self, run_id: str, record: dict[str, Any]) -> None:
        self._add_scored(self._dir(run_id) / "evals.jsonl", "env_steps", record, None, unique=False)

    def add_progress(self, run_id: str, record: dict[str, Any], keep: int) -> None:
        self._add_scored(self._dir(run_id) / "progress.jsonl", "updates", record, keep, unique=True)

    def _add_scored(self, path: Path, key: str, record: dict[str, Any], keep: int | None, unique: bool) -> None:
        """Append ``record`` at score ``record[key]`` after dropping records scored above it (``unique``: and
        at it); keep the newest ``keep`` (trimmed in rare large steps, not on every append)."""
        score = _score(record, key)
        if path not in self._lines:  # first write of this process (e.g. a resumed run): learn the file
            existing = _read_lines(path)
            self._lines[path] = len(existing)
            self._top[path] = max((_score(r, key) for r in existing), default=float("-inf"))
        if score < self._top[path] or (unique and score == self._top[path]):
            # the run went back (resumed from a checkpoint): drop what lies past it
            kept = [r for r in _read_lines(path) if (_score(r, key) < score if unique else _score(r, key) <= score)]
            _rewrite(path, kept)
            self._lines[path] = len(kept)
        _append(path, record)
        self._lines[path] += 1
        self._top[path] = score
        if keep is not None and self._lines[path] > 2 * keep:
            kept = _read_lines(path)[-keep:]
            _rewrite(path, kept)
            self._lines[path] = len(kept)

    # -- reads --
    def runs(self) -> list[RunRecord]:
        records = [self.run(p.parent.parent.name) for p in self.root.glob("*/runstore/run.json")]
        return sorted((r for r in records if r is not None), key=lambda r: r.started_at)

    def run(self, run_id: str) -> RunRecord | None:
        data = self._read_json(self._dir(run_id) / "run.json")
        return None if data is None else RunRecord.from_json(data)

    def heartbeats(self, run_id: str) -> dict[str, float]:
        return {k: float(v) for k, v in (self._read_json(self._dir(run_id) / "heartbeats.json") or {}).items()}

    def policy_version(self, run_id: str) -> int:
        meta = self._read_json(self._dir(run_id) / "policy.json")
        return -1 if meta is None else int(meta["version"])

    def latest_policy(self, run_id: str) -> PublishedPolicy | None:
        folder = self._dir(run_id)
        meta = self._read_json(folder / "policy.json")
        if meta is None:
            return None
        try:
            data = (folder / "policy.safetensors").read_bytes()
        except OSError:
            return None
        return PublishedPolicy(int(meta["version"]), data, float(meta["published_at"]))

    def wait_for_policy(self, run_id: str, after_version: int, timeout: float) -> PublishedPolicy | None:
        deadline = time.monotonic() + timeout
        while True:
            if self.policy_version(run_id) > after_version:
                return self.latest_policy(run_id)
            if time.monotonic() >= deadline:
                return None
            time.sleep(min(POLL_SECONDS, max(0.0, deadline - time.monotonic())))

    def evals(self, run_id: str) -> list[dict[str, Any]]:
        return _read_lines(self._dir(run_id) / "evals.jsonl")

    def progress(self, run_id: str) -> list[dict[str, Any]]:
        return _read_lines(self._dir(run_id) / "progress.jsonl")


def _append(path: Path, record: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as fh:
        fh.write(json.dumps(record, default=float) + "\n")


def _score(record: dict[str, Any], key: str) -> float:
    return float(record.get(key, 0))


def _rewrite(path: Path, records: list[dict[str, Any]]) -> None:
    atomic_write_bytes(path, "".join(json.dumps(r, default=float) + "\n" for r in records).encode())


def _read_lines(path: Path) -> list[dict[str, Any]]:
    try:
        text = path.read_text()
    except OSError:
        return []
    records = []
    for line in text.splitlines():
        try:
            records.append(json.loads(line))
        except ValueError:  # a torn last line after a crash
            continue
    return records
