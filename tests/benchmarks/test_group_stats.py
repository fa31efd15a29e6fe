"""benchmarks/group_stats.py's pure part: which agents touch which box."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("group_stats", ROOT / "benchmarks" / "group_stats.py")
assert _spec is not None and _spec.loader is not None
group_stats = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(group_stats)


def _touching_reference(agent_pos: np.ndarray, box_pos: np.ndarray, delivered: np.ndarray) -> np.ndarray:
    # An agent touches a box when it stands outside the 2x2 block and one of its four neighbours is in it.
    out = np.zeros((len(agent_pos), len(box_pos)), bool)
    for i, (r, c) in enumerate(agent_pos):
        for m, (br, bc) in enumerate(box_pos):
            block = {(br + a, bc + b) for a in (0, 1) for b in (0, 1)}
            neighbours = {(r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)}
            out[i, m] = (r, c) not in block and bool(neighbours & block) and not delivered[m]
    return out


def test_touching_on_a_hand_made_scene() -> None:
    # Box anchored at (3, 3) covers (3..4, 3..4).
    agents = np.array([[5, 3], [5, 4], [2, 2], [3, 5], [6, 3], [4, 2]])
    boxes = np.array([[3, 3]])
    got = group_stats.touching(agents, boxes, np.array([False]))
    assert got[:, 0].tolist() == [True, True, False, True, False, True]  # (2, 2) is diagonal, (6, 3) too far
    assert not group_stats.touching(agents, boxes, np.array([True])).any()  # a delivered box is gone


def test_touching_matches_a_loop_reference() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        agents = rng.integers(0, 9, size=(7, 2))
        boxes = rng.integers(0, 8, size=(3, 2))
        delivered = rng.random(3) < 0.3
        np.testing.assert_array_equal(group_stats.touching(agents, boxes, delivered),
                                      _touching_reference(agents, boxes, delivered))
