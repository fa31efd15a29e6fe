"""Versioned weight broadcast: published once per version, pulled by whoever needs it.

The learner's update returns the new weights as its own Ray object (put into
the object store once, by the task's return); the driver hands that
reference to the :class:`WeightStore` actor, which keeps only the newest
(version, reference) pair. Rollout workers ask the store, at the start of
each rollout, whether a version newer than theirs exists: the call is
answered at once (the store never waits on the learner), and only a worker
that is behind fetches the bytes. Old versions are released as soon as no
worker holds them, so the object store holds O(1) weight copies however long
the run.
"""

from __future__ import annotations

from typing import Any


class WeightStore:
    """The newest published (version, weights reference); plain Python, wrapped as a Ray actor."""

    def __init__(self) -> None:
        self._version = -1
        self._ref: list[Any] = []  # the ObjectRef wrapped in a list so Ray does not resolve it on the way in

    def publish(self, version: int, ref: list[Any]) -> int:
        """Make ``ref`` (a one-element list holding an ObjectRef of weight bytes) the newest; stale publishes are
        ignored. Returns the version held before (-1: none, so a publisher that published before knows the
        store was restarted and lost it)."""
        held = self._version
        if version > held:
            self._version = int(version)
            self._ref = ref
        return held

    def latest(self, have_version: int) -> tuple[int, list[Any]] | None:
        """(version, [ref]) when a version newer than ``have_version`` is published, else None."""
        if self._version > have_version:
            return self._version, self._ref
        return None

    def version(self) -> int:
        return self._version
