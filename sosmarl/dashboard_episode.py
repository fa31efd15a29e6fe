"""The latest rendered episode of a run's current policy (the dashboard's picture), rendered on demand.

The dashboard renders a published policy itself (one greedy episode from seed 0, as ``sosmarl render``
draws it: groups, decision order and affect scores), in a background thread, at most once per version and
per ``min_interval`` seconds, so a run needs no renderer of its own and nobody pays for pictures that nobody
watches. torch and the world are imported only when a first picture is asked for. It lives in the
application, above the run store it reads and the service whose run config it plays (docs/INTERFACES.md).
"""

from __future__ import annotations

import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from runstore.base import RunStore


@dataclass(frozen=True)
class Episode:
    version: int
    gif: bytes
    rendered_at: float


class EpisodeRenderer:
    """Renders each run's newest published policy to a GIF; ``latest`` never waits for a render."""

    def __init__(self, store: RunStore, min_interval: float = 20.0) -> None:
        self.store = store
        self.min_interval = min_interval
        self._episodes: dict[str, Episode] = {}
        self._busy: set[str] = set()
        self._last_try: dict[str, float] = {}
        self._errors: dict[str, str] = {}
        self._lock = threading.Lock()

    def latest(self, run_id: str) -> Episode | None:
        """The newest picture there is (None before the first), starting a render when a newer policy exists."""
        with self._lock:
            episode = self._episodes.get(run_id)
            due = (run_id not in self._busy
                   and time.monotonic() - self._last_try.get(run_id, -1e9) >= self.min_interval)
            if due:
                self._busy.add(run_id)
                self._last_try[run_id] = time.monotonic()
        if due:
            threading.Thread(target=self._render, args=(run_id, episode), daemon=True).start()
        return episode

    def error(self, run_id: str) -> str | None:
        return self._errors.get(run_id)

    def _render(self, run_id: str, previous: Episode | None) -> None:
        try:
            policy = self.store.latest_policy(run_id)
            record = self.store.run(run_id)
            if policy is None or record is None or (previous is not None and previous.version >= policy.version):
                return
            gif = render_policy_bytes(policy.data, record.config)
            with self._lock:
                self._episodes[run_id] = Episode(policy.version, gif, time.time())
                self._errors.pop(run_id, None)
        except Exception as err:  # noqa: BLE001 - shown on the page instead of a picture
            self._errors[run_id] = f"{type(err).__name__}: {err}"
        finally:
            with self._lock:
                self._busy.discard(run_id)


def render_policy_bytes(weights: bytes, run_config: dict[str, object]) -> bytes:
    """One greedy episode of the policy ``weights`` on its run's scenario and map, as GIF bytes."""
    import torch

    from actors.run_config import RunConfig
    from env_server.scenarios import apply_overrides, get_scenario
    from common.config_io import from_dict
    from sosmarl.playback import render_checkpoint

    torch.set_num_threads(1)  # a picture must not take the training run's cores
    config = from_dict(RunConfig, run_config)
    with tempfile.TemporaryDirectory() as folder:
        source, out = Path(folder) / "policy.safetensors", Path(folder) / "episode.gif"
        source.write_bytes(weights)
        scenario = apply_overrides(get_scenario(config.scenario), config.scenario_set)
        render_checkpoint(source, scenario, config.map_seed, out)
        return out.read_bytes()
