"""The part of a learner's checkpoint every baseline learner shares: counters, the minibatch rng, torch's rng."""

from __future__ import annotations

from typing import Any

import torch

from learner.update import _rng_from_state, _rng_state


def counters_state(learner: Any, names: tuple[str, ...] = ("version", "updates")) -> dict[str, object]:
    """The integer counters ``names`` of ``learner``, its numpy ``rng`` and torch's global rng state."""
    return {**{n: int(getattr(learner, n)) for n in names}, "rng": _rng_state(learner.rng),
            "torch_rng": torch.get_rng_state()}


def load_counters(learner: Any, state: dict[str, Any], names: tuple[str, ...] = ("version", "updates")) -> None:
    """Restore what :func:`counters_state` saved."""
    for n in names:
        setattr(learner, n, int(state[n]))
    learner.rng = _rng_from_state(state["rng"])
    torch.set_rng_state(state["torch_rng"])
