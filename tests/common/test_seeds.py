"""Named seed streams (common/seeds.py)."""

from __future__ import annotations

import numpy as np
import pytest

from common.seeds import Stream, stream_seed


def test_streams_are_deterministic_and_in_range() -> None:
    assert stream_seed(3, Stream.ROLLOUT, 2) == stream_seed(3, Stream.ROLLOUT, 2)
    seeds = [stream_seed(seed, stream, index) for seed in range(4) for stream in Stream for index in range(50)]
    assert all(0 <= s < 2**63 for s in seeds)
    np.random.default_rng(seeds[0])  # numpy and torch take them
    assert len(set(seeds)) == len(seeds)  # no two (seed, stream, index) share a seed


def test_the_offsets_it_replaces_no_longer_collide() -> None:
    # with seed * 1000 + worker + 1, run 1's worker 0 drew run 0's worker 1000's numbers
    assert stream_seed(1, Stream.ROLLOUT, 0) != stream_seed(0, Stream.ROLLOUT, 1000)
    # and a stream under a worker's seed differs from the worker's own
    worker = stream_seed(0, Stream.ROLLOUT, 0)
    assert stream_seed(worker, Stream.CURRICULUM) not in {worker, stream_seed(0, Stream.CURRICULUM)}


def test_the_stream_values_are_fixed() -> None:
    # a renumbering would silently change every run's random numbers
    assert [int(s) for s in Stream] == [1, 2, 3, 4, 5, 6]
    assert stream_seed(0, Stream.ROLLOUT, 0) == int(
        np.random.SeedSequence(0, spawn_key=(1, 0)).generate_state(1, np.uint64)[0] >> np.uint64(1))


def test_negative_seeds_are_refused() -> None:
    with pytest.raises(ValueError, match="seed and index must be >= 0"):
        stream_seed(-1, Stream.PROBE)
