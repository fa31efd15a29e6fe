"""PhaseClock adds each lap's seconds under its phase (with an injected clock)."""

from __future__ import annotations

from learner.phase_clock import PhaseClock


def test_laps_add_up_per_phase_and_to_the_total() -> None:
    ticks = iter([10.0, 10.5, 12.0, 12.25, 13.0, 13.0])
    clock = PhaseClock(lambda: next(ticks))
    assert clock.lap("a") == 0.5
    assert clock.lap("b") == 1.5
    assert clock.lap("a") == 0.25
    assert clock.lap("c") == 0.75
    assert clock.phases == {"a": 0.75, "b": 1.5, "c": 0.75}
    assert clock.total() == 3.0 == sum(clock.phases.values())
