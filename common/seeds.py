"""Named seed streams: every random generator of a run derives from the run's seed and a stream.

Offsets such as ``seed * 1000 + worker + 1`` or ``seed + 17`` let streams of different roles and runs
coincide (seed 1's worker 0 drew what seed 0's worker 1000 drew, and the in-process runner and the service
gave worker 0 different seeds). A :class:`numpy.random.SeedSequence` keyed by ``(stream, index)`` gives
statistically independent streams for every run seed, role and index, and the same ones wherever the
same role runs (in process or as a Ray actor).
"""

from __future__ import annotations

import enum

import numpy as np


class Stream(enum.IntEnum):
    """The roles that draw random numbers (the values are part of the streams: never renumber)."""

    ROLLOUT = 1
    """A rollout worker (index: worker id): its environment copies and its policy's sampling."""
    CURRICULUM = 2
    """A rollout worker's start curriculum (keyed under the worker's own seed)."""
    PROBE = 3
    """A counterfactual-probe worker (index: pool slot)."""
    SCORING = 4
    """The learner's scoring minibatches."""
    CRITIC_REPLAY = 5
    """The SOS learner's critic replay."""
    EPISODE_REPLAY = 6
    """The QMIX/VDN learner's episode replay."""


def stream_seed(seed: int, stream: Stream, index: int = 0) -> int:
    """A seed in [0, 2**63) for ``stream`` number ``index`` under the run's ``seed`` (>= 0)."""
    if seed < 0 or index < 0:
        raise ValueError(f"seed and index must be >= 0, got seed={seed}, index={index}")
    state = np.random.SeedSequence(entropy=seed, spawn_key=(int(stream), index)).generate_state(1, np.uint64)
    return int(state[0] >> np.uint64(1))  # 63 bits: any consumer (torch, numpy, Python) takes it
