"""tests/waiting.py: wait_until returns the first true value, and a timeout names what was awaited."""

from __future__ import annotations

import time

import pytest

from tests.waiting import wait_until


def test_the_first_true_value_comes_back_as_soon_as_there_is_one() -> None:
    values = iter([0, None, "", [3]])
    started = time.monotonic()
    assert wait_until(lambda: next(values), timeout=5.0, interval=0.01) == [3]
    assert time.monotonic() - started < 1.0


def test_a_timeout_names_what_was_awaited_and_the_last_value() -> None:
    with pytest.raises(AssertionError, match=r"timed out after 0.05 s waiting for the answer \(last: 0\)"):
        wait_until(lambda: 0, timeout=0.05, interval=0.01, what="the answer")
