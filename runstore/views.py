"""Read-side views of a run store shared by ``sosmarl runs`` and the dashboard (plain JSON-ready data)."""

from __future__ import annotations

from typing import Any

from runstore.base import RunRecord, RunStore


def run_row(store: RunStore, record: RunRecord, now: float) -> dict[str, Any]:
    """One run's line of ``sosmarl runs``: status (lost when its heartbeats stopped) and latest figures."""
    status, age = store.effective_status(record, now)
    s = record.summary
    return {"run_id": record.run_id, "status": status.value, "scenario": record.config.get("scenario"),
            "env_steps": int(s.get("env_steps", 0)), "updates": int(s.get("updates", 0)),
            "success_rate": s.get("success_rate"), "eval_success": s.get("eval_success"),
            "heartbeat_age": age, "started_at": record.started_at, "stopped_at": record.stopped_at,
            "host": record.host}


def downsample(records: list[dict[str, Any]], most: int) -> list[dict[str, Any]]:
    """At most ``most`` records, evenly spaced, the newest always kept (a chart needs no more points)."""
    if len(records) <= most:
        return records
    step = len(records) / most
    picked = [records[int(i * step)] for i in range(most - 1)]
    return [*picked, records[-1]]
