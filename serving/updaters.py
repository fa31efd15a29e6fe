"""Newer policy versions swapped into a serving :class:`~serving.holder.PolicyHolder` while it serves.

:class:`RunWatcher` polls a run directory and loads each newly written policy version (a checkpoint or the
final ``policy.safetensors``) without a restart; :class:`StoreFollower` waits on a run store for each
version a run publishes there (``serve-policy --follow``). Either way the version served keeps serving when
a newer one does not load or the store is away.
"""

from __future__ import annotations

import abc
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Self

from learner.checkpoint import CHECKPOINT_PATTERN
from learner.config import ConfigError
from learner.weights_io import policy_from_bytes
from runstore.base import RunStore, StoreUnavailable
from serving.holder import Loader, PolicyHolder, ServedPolicy

def _file_id(path: Path) -> tuple[str, int, int] | None:
    try:
        stat = path.stat()
    except OSError:
        return None
    return (path.name, stat.st_mtime_ns, stat.st_size)


def newest_weights(run_dir: Path) -> Path | None:
    """The most recently written policy file of a run: ``policy.safetensors`` or its newest checkpoint."""
    found = [run_dir / "policy.safetensors"]
    checkpoints = run_dir / "checkpoints"
    if checkpoints.is_dir():
        found += sorted(p for p in checkpoints.iterdir() if CHECKPOINT_PATTERN.match(p.name))[-1:]
    dated = [(ident[1], p) for p in found if (ident := _file_id(p)) is not None]
    return max(dated)[1] if dated else None


class PolicyUpdater(abc.ABC):
    """A daemon thread that swaps newer versions into ``holder`` (``_loop``) until ``stop``."""

    def __init__(self, holder: PolicyHolder, name: str, log: Callable[[str], None] | None) -> None:
        self.holder = holder
        self.log = log or (lambda line: print(line, file=sys.stderr, flush=True))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)

    def start(self) -> Self:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()

    @abc.abstractmethod
    def _loop(self) -> None:
        """The thread's body: look for newer versions until ``self._stop`` is set (each source its own way)."""


class RunWatcher(PolicyUpdater):
    """Polls a run directory and swaps each newer policy version into the holder (a daemon thread)."""

    def __init__(self, holder: PolicyHolder, run_dir: Path, loader: Loader, poll_s: float = 1.0,
                 log: Callable[[str], None] | None = None) -> None:
        super().__init__(holder, "sosmarl-policy-watch", log)
        self.run_dir, self.loader, self.poll_s = run_dir, loader, poll_s
        self._seen: tuple[str, int, int] | None = None  # the file last looked at (loaded or rejected)

    def poll(self) -> bool:
        """Look once; True when a newer version was swapped in."""
        path = newest_weights(self.run_dir)
        ident = None if path is None else _file_id(path)
        if path is None or ident is None or ident == self._seen:
            return False
        self._seen = ident
        try:
            policy, version = self.loader(path)
        except (ValueError, OSError) as err:  # a file pruned under us, a foreign file: keep serving
            self.log(f"watch: skipped {path}: {err}")
            return False
        if version <= self.holder.current.version:
            return False
        self.holder.swap(ServedPolicy(policy, version, str(path)))
        self.log(f"watch: now serving policy version {version} from {path}")
        return True

    def _loop(self) -> None:
        while not self._stop.wait(self.poll_s):
            self.poll()


class StoreFollower(PolicyUpdater):
    """Swaps in each newer version a run publishes to its run store (a daemon thread).

    It waits on the store's notification (Redis pub/sub; the local store polls its version file) in waits
    of at most ``wait_s``, so that ``stop`` returns promptly. A store that is away is one line on stderr,
    retried with backoff, and another once it is back; a version that does not load is skipped with a line.
    Either way the version served keeps serving.
    """

    def __init__(self, holder: PolicyHolder, store: RunStore, run_id: str, wait_s: float = 1.0,
                 retry_s: tuple[float, float] = (0.5, 30.0), log: Callable[[str], None] | None = None) -> None:
        super().__init__(holder, "sosmarl-policy-follow", log)
        self.store, self.run_id, self.wait_s, self.retry_s = store, run_id, wait_s, retry_s
        self._after = holder.current.version  # versions up to this one are served or were skipped
        self._away = False  # the store failed the last wait

    def poll(self, timeout: float) -> bool:
        """Wait up to ``timeout`` seconds; True when a newer version was swapped in. Raises StoreUnavailable."""
        published = self.store.wait_for_policy(self.run_id, self._after, timeout)
        if self._away:  # said before a swap, so that the lines come in the order things happened
            self._away = False
            self.log(f"follow: the run store is back, following {self.run_id} again")
        if published is None or published.version <= self._after:
            return False
        self._after = published.version
        try:
            policy, _ = policy_from_bytes(published.data)
        except (ConfigError, ValueError, RuntimeError) as err:  # not policy weights, or not of this model
            self.log(f"follow: skipped version {published.version} of {self.run_id}: {err}")
            return False
        self.holder.swap(ServedPolicy(policy, published.version, f"{self.run_id} in the {self.store.description}"))
        self.log(f"follow: now serving policy version {published.version} of {self.run_id}")
        return True

    def _loop(self) -> None:
        delay = self.retry_s[0]
        while not self._stop.is_set():
            try:
                self.poll(self.wait_s)
            except StoreUnavailable as err:
                if not self._away:
                    self.log(f"follow: warning: run store unavailable, still serving version "
                             f"{self.holder.current.version}, retrying: {err}")
                self._away = True
                self._stop.wait(delay)
                delay = min(2 * delay, self.retry_s[1])
                continue
            delay = self.retry_s[0]
