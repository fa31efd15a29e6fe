"""A short training run watched from outside while it goes: its Redis run store drops the connection
(``CLIENT KILL``) and then goes away for a while; a real Prometheus server (Debian's ``prometheus``) scrapes it
with the shipped config; a real headless browser (Debian's ``chromium``) loads the dashboard of its store."""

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

from runstore.base import RunStatus
from tests.runstore.live_run import LiveRun, free_port, live_run
from tests.runstore.store_helpers import kill_test_db_clients, redis_url, require_redis

pytestmark = [pytest.mark.redis, pytest.mark.ray, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "deploy" / "prometheus" / "prometheus.yml"


def _faults(run: LiveRun, p: object) -> None:
    """The store's connection is killed after the 2nd update; Redis is away from the 4th to the 9th."""
    updates = getattr(p, "updates")
    run.events["latest"] = updates
    if updates >= 2 and "killed" not in run.events:
        run.events["killed"] = kill_test_db_clients()
    elif updates >= 4 and "down" not in run.events:
        run.proxy.down()
        run.events["down"] = updates
    elif updates >= 9 and "up" not in run.events:
        run.proxy.up()
        run.events["up"] = updates


@pytest.fixture(scope="module")
def run(ray_cluster: object, tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveRun]:
    """One run for every test here (a training run is the slow part of each); its keys are deleted after."""
    require_redis()
    from runstore.redis_store import RedisRunStore

    live = live_run(tmp_path_factory.mktemp("live"), _faults)
    started = next(live)
    try:
        yield started
    finally:
        live.close()
        cleaner = RedisRunStore(redis_url())
        cleaner.delete_run(started.run_id)
        cleaner.close()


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
        assert run.ready.wait(180) and not run.result, run.result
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
    from sosmarl.dashboard import Dashboard
    from runstore.redis_store import RedisRunStore

    # The dashboard reads Redis directly (not through the relay the run's writes take).
    dashboard = Dashboard(RedisRunStore(redis_url()), free_port(), render_interval=1.0).start()
    try:
        assert run.ready.wait(180) and not run.result, run.result
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # the first picture: a published policy, rendered by the dashboard
            detail = json.loads(_get(dashboard.url + f"api/runs/{run.run_id}")[1])
            if detail["episode_version"] is not None and len(detail["progress"]) >= 3 and detail["evals"]:
                break
            time.sleep(0.5)
        assert detail["episode_version"] is not None, detail.get("episode_error")
        assert detail["status"] == "running" and detail["heartbeats"]
        status, gif = _get(dashboard.url + f"api/runs/{run.run_id}/episode.gif")
        assert status == 200 and gif[:6] in (b"GIF87a", b"GIF89a")

        artifacts = Path(os.environ.get("SOSMARL_TEST_ARTIFACTS", ROOT / "out" / "test-artifacts"))
        artifacts.mkdir(parents=True, exist_ok=True)
        shot = artifacts / "dashboard.png"
        # One browser start: the DOM after the page's scripts ran (virtual time: its polls) and a screenshot.
        dom = subprocess.run(
            [browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--window-size=1400,1500",
             "--virtual-time-budget=5000", f"--user-data-dir={tmp_path / 'profile'}", "--dump-dom",
             f"--screenshot={shot}", dashboard.url],
            capture_output=True, text=True, timeout=90).stdout
        assert f'data-id="{run.run_id}"' in dom and "status-running" in dom  # the runs table
        points = {m.group(1): int(m.group(2)) for m in re.finditer(r'<canvas id="chart-(\w+)" [^>]*data-points="(\d+)"', dom)}
        assert set(points) == {"success", "return", "losses", "entropy", "throughput", "lag"}, points
        assert all(n > 0 for n in points.values()), points  # every chart drew data of the running job
        assert 'alt="episode"' in dom and re.search(r'id="eval-body"[^>]*>success <b>\d+%</b>', dom), dom[-3000:]
        assert shot.is_file() and shot.stat().st_size > 10_000
    finally:
        dashboard.close()


def test_store_records_survive_a_killed_connection_and_an_outage(run: LiveRun) -> None:
    """Training went on through both faults, the writer warned and reconnected, and nothing was lost."""
    from runstore.redis_store import RedisRunStore

    deadline = time.monotonic() + 180
    while time.monotonic() < deadline and not run.result and not (
            "up" in run.events and run.events["latest"] >= run.events["up"] + 2):  # a few updates after the outage
        time.sleep(0.2)
    progress = run.finish()
    assert run.events.get("killed", 0) >= 1 and "down" in run.events and "up" in run.events, run.events
    assert any("unavailable" in w for w in run.warnings) and any("is back" in w for w in run.warnings), run.warnings
    assert progress.updates > run.events["up"]  # it trained on after the outage too
    prom = (run.run_dir.root / "metrics.prom").read_text()  # the outage is in the run's metrics too
    assert float(re.search(r"^sosmarl_run_store_outages_total (\S+)$", prom, re.M).group(1)) >= 1
    assert re.search(r"^sosmarl_run_store_up 1\.0$", prom, re.M)

    direct = RedisRunStore(redis_url())
    record = direct.run(run.run_id)
    assert record is not None and record.status is RunStatus.STOPPED and record.stopped_at is not None
    assert record.summary["updates"] == progress.updates and record.summary["env_steps"] == progress.env_steps
    # every update's progress record and every evaluation arrived, in order
    logged = [r["updates"] for r in run.run_dir.read_jsonl("metrics.jsonl")]
    assert [r["updates"] for r in direct.progress(run.run_id)] == logged == list(range(1, progress.updates + 1))
    assert len(direct.evals(run.run_id)) == len(run.run_dir.read_jsonl("eval.jsonl")) >= 1
    assert {"driver", "learner", "rollout-0", "rollout-1"} <= set(direct.heartbeats(run.run_id))
    final = direct.latest_policy(run.run_id)
    assert final is not None and final.version >= progress.policy_version  # the final one, after the update in flight
    assert final.data == run.run_dir.policy_path.read_bytes()
    direct.close()
