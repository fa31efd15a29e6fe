"""Metric names follow Prometheus conventions, and the shipped Prometheus and Grafana files name real metrics."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml
from prometheus_client import generate_latest

from actors.metrics import RunMetrics
from protos.transport import GrpcMetrics

ROOT = Path(__file__).resolve().parents[2]
DIMENSIONLESS_HISTOGRAMS = {"sosmarl_policy_lag"}
"""Histograms of counts, not durations: policy versions have no base unit."""


def _metric_types() -> dict[str, str]:
    """Name -> type of every metric a run or a gRPC server exports (the TYPE lines, present for labelled
    metrics too)."""
    text = RunMetrics().exposition().decode() + generate_latest(GrpcMetrics().registry).decode()
    types = dict(re.findall(r"^# TYPE (\S+) (\S+)$", text, flags=re.M))
    return {name: kind for name, kind in types.items() if not name.endswith("_created")}


def test_metric_names_follow_prometheus_conventions() -> None:
    types = _metric_types()
    assert len(types) >= 25
    for name, kind in types.items():
        assert name.startswith("sosmarl_"), name
        assert re.fullmatch(r"[a-z][a-z0-9_]*", name), name
        if kind == "counter":
            assert name.endswith("_total"), f"counter {name} must end in _total"
        else:
            assert not name.endswith("_total"), f"{kind} {name} must not end in _total"
        if kind == "histogram" and name not in DIMENSIONLESS_HISTOGRAMS:
            assert name.endswith("_seconds"), f"histogram {name}: durations in seconds, named _seconds"
        assert not re.search(r"_(ms|milliseconds|minutes|percent)(_|$)", name), f"{name}: use base units"
    # the figures the issue asks for are all there
    for name in ("sosmarl_loss", "sosmarl_policy_kl", "sosmarl_policy_entropy", "sosmarl_policy_lag",
                 "sosmarl_policy_version", "sosmarl_queue_depth", "sosmarl_probe_labels_total",
                 "sosmarl_probe_label_lag_seconds", "sosmarl_learner_update_seconds", "sosmarl_weight_broadcast_seconds",
                 "sosmarl_rollout_seconds", "sosmarl_probe_compute_seconds", "sosmarl_grpc_requests_total",
                 "sosmarl_grpc_request_seconds"):
        assert name in types, name


@pytest.mark.slow  # starts a process (the fast lane starts none)
def test_prometheus_config_parses_and_promtool_accepts_it() -> None:
    path = ROOT / "deploy" / "prometheus" / "prometheus.yml"
    config = yaml.safe_load(path.read_text())
    jobs = {job["job_name"]: job for job in config["scrape_configs"]}
    assert jobs["sosmarl"]["static_configs"][0]["targets"] == ["127.0.0.1:9100"]
    assert jobs["ray"]["file_sd_configs"][0]["files"] == ["/tmp/ray/prom_metrics_service_discovery.json"]
    assert jobs["sosmarl-serve"]["static_configs"][0]["targets"] == ["127.0.0.1:9101", "127.0.0.1:9102"]
    if shutil.which("promtool") is None:
        pytest.skip("no promtool (Debian package prometheus, installed by scripts/setup.sh)")
    check = subprocess.run(["promtool", "check", "config", str(path)], capture_output=True, text=True, timeout=60)
    assert check.returncode == 0, check.stdout + check.stderr


def test_grafana_dashboard_names_real_metrics() -> None:
    dashboard = json.loads((ROOT / "deploy" / "grafana" / "sosmarl-training.json").read_text())
    types = _metric_types()
    exprs = [t["expr"] for p in dashboard["panels"] for t in p["targets"]]
    assert len(dashboard["panels"]) >= 10 and exprs
    used = set()
    for expr in exprs:
        for token in re.findall(r"sosmarl_[a-z0-9_]+", expr):
            base = re.sub(r"_(bucket|count|sum)$", "", token)
            assert token in types or (base in types and types[base] == "histogram"), f"{token} in {expr!r}"
            used.add(base if base in types else token)
    # every metric a run exports has a place on the dashboard
    assert set(types) - used == set(), set(types) - used
