"""A short training run watched from outside while it goes: a real Prometheus server (Debian's ``prometheus``)
scrapes it with the shipped config, and a real headless browser (Debian's ``chromium``) loads the dashboard."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import time
import urllib.parse
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml
from live_run import LiveRun, free_port, live_run

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "deploy" / "prometheus" / "prometheus.yml"


@pytest.fixture(scope="module")
def run(ray_cluster: object, tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveRun]:
    """One run for both tests (a training run is the slow part of each)."""
    if shutil.which("prometheus") is None and shutil.which("chromium") is None:
        pytest.skip("neither `prometheus` nor `chromium`: `bash scripts/setup.sh` installs both Debian packages")
    yield from live_run(tmp_path_factory.mktemp("live"))


def _query(port: int, expr: str) -> list[dict]:
    url = f"http://127.0.0.1:{port}/api/v1/query?" + urllib.parse.urlencode({"query": expr})
    with urllib.request.urlopen(url, timeout=5) as reply:
        body = json.load(reply)
    assert body["status"] == "success", body
    return body["data"]["result"]


def test_prometheus_scrapes_a_training_run(run: LiveRun, tmp_path: Path) -> None:
    if shutil.which("prometheus") is None:
        pytest.skip("no `prometheus` binary: `bash scripts/setup.sh` installs Debian's package prometheus")
    # The shipped config, pointed at this run's port and scraping every second.
    config = yaml.safe_load(SHIPPED.read_text())
    job = next(j for j in config["scrape_configs"] if j["job_name"] == "sosmarl")
    assert job["static_configs"][0]["targets"] == ["127.0.0.1:9100"]
    job["static_configs"][0]["targets"] = [f"127.0.0.1:{run.metrics_port}"]
    config["global"]["scrape_interval"] = "1s"
    (tmp_path / "prometheus.yml").write_text(yaml.safe_dump(config))
    port = free_port()
    server = subprocess.Popen(
        ["prometheus", f"--config.file={tmp_path / 'prometheus.yml'}", f"--storage.tsdb.path={tmp_path / 'data'}",
         f"--web.listen-address=127.0.0.1:{port}"],
        stdout=subprocess.DEVNULL, stderr=(tmp_path / "prometheus.log").open("w"),
    )
    try:
        assert run.first_updates.wait(120) and not run.error, run.error
        deadline = time.monotonic() + 60
        found: dict[str, float] = {}
        wanted = ("sosmarl_env_steps_total", "sosmarl_learner_update_seconds_count",
                  'sum(sosmarl_rollout_env_steps_total)', 'sosmarl_loss{name="td"}', "sosmarl_policy_version")
        while time.monotonic() < deadline and len(found) < len(wanted):
            for expr in wanted:
                try:
                    result = _query(port, expr)
                except OSError:  # still starting
                    break
                if result and float(result[0]["value"][1]) != 0:
                    found[expr] = float(result[0]["value"][1])
            time.sleep(0.5)
        assert set(found) == set(wanted), (found, (tmp_path / "prometheus.log").read_text()[-2000:])
        assert found["sosmarl_env_steps_total"] > 0
        # the rollout actors' own figures reached Prometheus too, labelled per worker
        workers = {r["metric"]["worker"] for r in _query(port, "sosmarl_rollout_seconds_count")}
        assert workers == {"0", "1"}
    finally:
        server.terminate()
        server.wait(timeout=20)


def _get(url: str) -> tuple[int, bytes]:
    with urllib.request.urlopen(url, timeout=10) as reply:
        return reply.status, reply.read()


def test_dashboard_in_a_headless_browser(run: LiveRun, tmp_path: Path) -> None:
    """The page loads in Chromium, its charts fill from the running job, the episode picture shows; the
    screenshot is kept (out/test-artifacts/dashboard.png, or $SOSMARL_TEST_ARTIFACTS)."""
    browser = shutil.which("chromium")
    if browser is None:
        pytest.skip("no `chromium` binary: `bash scripts/setup.sh` installs Debian's package chromium")
    from runstore.dashboard import Dashboard
    from runstore.local import LocalRunStore

    dashboard = Dashboard(LocalRunStore(run.store_root), free_port(), render_interval=1.0).start()
    try:
        assert run.first_updates.wait(120) and not run.error, run.error
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:  # the first picture: a published policy, rendered by the dashboard
            detail = json.loads(_get(dashboard.url + f"api/runs/{run.run_id}")[1])
            if detail["episode_version"] is not None and len(detail["progress"]) >= 3:
                break
            time.sleep(0.5)
        assert detail["episode_version"] is not None, detail.get("episode_error")
        assert detail["status"] == "running" and detail["heartbeats"]
        status, gif = _get(dashboard.url + f"api/runs/{run.run_id}/episode.gif")
        assert status == 200 and gif[:6] in (b"GIF87a", b"GIF89a")

        common = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                  "--window-size=1400,1500", "--virtual-time-budget=8000", f"--user-data-dir={tmp_path / 'profile'}"]
        dom = subprocess.run([*common, "--dump-dom", dashboard.url], capture_output=True, text=True, timeout=90).stdout
        assert f'data-id="{run.run_id}"' in dom and "status-running" in dom  # the runs table
        points = {m.group(1): int(m.group(2)) for m in re.finditer(r'<canvas id="chart-(\w+)" [^>]*data-points="(\d+)"', dom)}
        assert set(points) == {"success", "return", "losses", "entropy", "throughput", "lag"}, points
        assert all(n > 0 for n in points.values()), points  # every chart drew data of the running job
        assert 'alt="episode"' in dom and "latest greedy evaluation" in dom

        artifacts = Path(os.environ.get("SOSMARL_TEST_ARTIFACTS", ROOT / "out" / "test-artifacts"))
        artifacts.mkdir(parents=True, exist_ok=True)
        shot = artifacts / "dashboard.png"
        subprocess.run([*common, f"--screenshot={shot}", dashboard.url], capture_output=True, timeout=90)
        assert shot.is_file() and shot.stat().st_size > 10_000
    finally:
        dashboard.close()
