"""``wait_until``: the one way a test waits for something another thread or process does.

A fixed ``time.sleep(0.3)`` is a guess at how long the other side takes: too short on a busy machine (a
flaky failure), too long everywhere else (a slow suite). Polling a condition against a deadline waits as
long as needed and no longer, and a timeout fails with what was awaited.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")


def wait_until(condition: Callable[[], T], timeout: float = 30.0, interval: float = 0.02, what: str = "") -> T:
    """Call ``condition`` every ``interval`` seconds until it returns something true, and return that.

    Raises AssertionError after ``timeout`` seconds, naming ``what`` (or the condition) and the last value.
    """
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() >= deadline:
            name = what or getattr(condition, "__qualname__", repr(condition))
            raise AssertionError(f"timed out after {timeout:g} s waiting for {name} (last: {value!r})")
        time.sleep(interval)
