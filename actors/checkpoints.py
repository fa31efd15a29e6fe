"""Checkpoint naming, timing and pruning of a run, in one place (the learner actor writes the files).

One save is in flight at a time: a new one first waits for the previous one. A save is pruned as
soon as it completes, so never more than ``keep`` checkpoints stay behind (one more shows only in the
moment between a write completing and the driver seeing it).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from learner.checkpoint import checkpoint_path, prune_checkpoints

Save = Callable[[Path], Any]
"""Starts writing the checkpoint to the path; returns what ``wait`` waits on (a Ray ref in the service)."""


class CheckpointSchedule:
    """When to checkpoint, what the file is called, and which files to delete afterwards."""

    def __init__(self, directory: Path, every: int, keep: int, wait: Callable[[Any], object]) -> None:
        self.directory, self.every, self.keep = directory, every, keep
        self._wait = wait
        self.pending: Any = None
        """The save in flight (None: none)."""

    def due(self, updates: int) -> bool:
        return updates % self.every == 0

    def path(self, updates: int) -> Path:
        return checkpoint_path(self.directory, updates)

    def start(self, updates: int, save: Save) -> None:
        """Begin the checkpoint after ``updates`` updates (after the previous one completes)."""
        self.finish()
        self.pending = save(self.path(updates))

    def finish(self) -> None:
        """Wait for the save in flight (if any), then prune."""
        if self.pending is not None:
            pending, self.pending = self.pending, None
            self._wait(pending)
            prune_checkpoints(self.directory, self.keep)

    def abandon(self) -> None:
        """Forget the save in flight: its writer died (an incomplete write never replaces a file)."""
        self.pending = None

    def write_now(self, updates: int, save: Save) -> Path:
        """A checkpoint written before this returns (the final one)."""
        self.start(updates, save)
        self.finish()
        return self.path(updates)
