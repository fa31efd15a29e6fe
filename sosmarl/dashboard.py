"""The dashboard: one page on 127.0.0.1 that shows every run of a run store while it goes.

``sosmarl dashboard [--port P]`` serves it on its own, ``sosmarl train --dashboard`` beside a training run.
A standard-library HTTP server answers the page (``dashboard.html``, no external scripts: it works offline)
and a small JSON API the page polls every two seconds:

    GET /                          the page
    GET /api/runs                  the runs: status (lost when heartbeats stopped), steps, success, heartbeat age
    GET /api/runs/ID               one run: its row, progress records (learning curves), evaluations, heartbeats
    GET /api/runs/ID/episode.gif   the latest rendered episode of the run's newest published policy (204 before one)

Nothing is written; the store is only read, so any number of dashboards can watch one store.
"""

from __future__ import annotations

import json
import threading
import time
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any
from urllib.parse import unquote, urlsplit

from runstore.base import RunStore, StoreUnavailable
from runstore.views import downsample, run_row
from sosmarl.dashboard_episode import EpisodeRenderer

DEFAULT_PORT = 8270
"""Next to Ray's own dashboard (8265)."""
CHART_POINTS = 600
"""Progress records sent per run: enough for a smooth curve, small enough to poll every two seconds."""


class Dashboard:
    """The server; ``start`` serves from a daemon thread, ``serve_forever`` in the caller's."""

    def __init__(self, store: RunStore, port: int = DEFAULT_PORT, host: str = "127.0.0.1",
                 render_interval: float = 20.0) -> None:
        self.store = store
        self.renderer = EpisodeRenderer(store, render_interval)
        self.page = resources.files("sosmarl").joinpath("dashboard.html").read_bytes()
        self.server = ThreadingHTTPServer((host, port), _handler(self))
        self.server.daemon_threads = True

    @property
    def url(self) -> str:
        host, port = self.server.server_address[:2]
        return f"http://{host}:{port}/"

    def start(self) -> Dashboard:
        threading.Thread(target=self.server.serve_forever, name="dashboard", daemon=True).start()
        return self

    def serve_forever(self) -> None:
        self.server.serve_forever()

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()

    # -- the API's answers --
    def runs(self) -> list[dict[str, Any]]:
        now = time.time()
        return [run_row(self.store, r, now) for r in self.store.runs()]

    def run(self, run_id: str) -> dict[str, Any] | None:
        record = self.store.run(run_id)
        if record is None:
            return None
        now = time.time()
        episode = self.renderer.latest(run_id)
        return {
            **run_row(self.store, record, now),
            "progress": downsample(self.store.progress(run_id), CHART_POINTS),
            "evals": self.store.evals(run_id),
            "heartbeats": {k: now - v for k, v in self.store.heartbeats(run_id).items()},
            "policy_version": self.store.policy_version(run_id),
            "episode_version": None if episode is None else episode.version,
            "episode_error": self.renderer.error(run_id),
            "run_dir": record.run_dir, "config": record.config,
        }


def _handler(dashboard: Dashboard) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - quiet: the page polls
            pass

        def _send(self, status: HTTPStatus, body: bytes, kind: str) -> None:
            self.send_response(status)
            self.send_header("Content-Type", kind)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(body)

        def _json(self, data: Any, status: HTTPStatus = HTTPStatus.OK) -> None:
            self._send(status, json.dumps(data, default=float).encode(), "application/json")

        def do_GET(self) -> None:  # noqa: N802 - the http.server API
            parts = [unquote(p) for p in urlsplit(self.path).path.strip("/").split("/") if p]
            try:
                if not parts:
                    self._send(HTTPStatus.OK, dashboard.page, "text/html; charset=utf-8")
                elif parts == ["api", "runs"]:
                    self._json(dashboard.runs())
                elif len(parts) == 3 and parts[:2] == ["api", "runs"]:
                    data = dashboard.run(parts[2])
                    self._json(data if data is not None else {"error": f"no run {parts[2]!r}"},
                               HTTPStatus.OK if data is not None else HTTPStatus.NOT_FOUND)
                elif len(parts) == 4 and parts[:2] == ["api", "runs"] and parts[3] == "episode.gif":
                    episode = dashboard.renderer.latest(parts[2])
                    if episode is None:
                        self._send(HTTPStatus.NO_CONTENT, b"", "image/gif")
                    else:
                        self._send(HTTPStatus.OK, episode.gif, "image/gif")
                else:
                    self._json({"error": "not found"}, HTTPStatus.NOT_FOUND)
            except StoreUnavailable as err:
                self._json({"error": str(err)}, HTTPStatus.SERVICE_UNAVAILABLE)

    return Handler
