"""benchmarks/group_stats.py's pure part: which agents stand next to which side of which box."""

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
    # The side is the direction from the agent's cell to its neighbour inside the 2x2 block.
    out = np.zeros((len(agent_pos), len(box_pos)), np.int8)
    for i, (r, c) in enumerate(agent_pos):
        for m, (br, bc) in enumerate(box_pos):
            block = {(br + a, bc + b) for a in (0, 1) for b in (0, 1)}
            if (r, c) in block or delivered[m]:
                continue
            for side, neighbour in ((1, (r + 1, c)), (2, (r - 1, c)), (3, (r, c + 1)), (4, (r, c - 1))):
                if neighbour in block:
                    out[i, m] = side
    return out


def test_touching_on_a_hand_made_scene() -> None:
    # Box anchored at (3, 3) covers (3..4, 3..4).
    agents = np.array([[5, 3], [5, 4], [2, 2], [3, 5], [6, 3], [4, 2], [2, 4]])
    boxes = np.array([[3, 3]])
    got = group_stats.touching(agents, boxes, np.array([False]))
    assert got[:, 0].tolist() == [2, 2, 0, 4, 0, 3, 1]  # below, below, diagonal, right, too far, left, above
    assert not group_stats.touching(agents, boxes, np.array([True])).any()  # a delivered box is gone
    i, j = group_stats.pairs_at_boxes(got, same_side=True)
    assert list(zip(i.tolist(), j.tolist())) == [(0, 1)]  # only the two below can push it together
    i, j = group_stats.pairs_at_boxes(got, same_side=False)
    assert len(i) == 10  # any two of the five next to it


def test_touching_matches_a_loop_reference() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        agents = rng.integers(0, 9, size=(7, 2))
        boxes = rng.integers(0, 8, size=(3, 2))
        delivered = rng.random(3) < 0.3
        np.testing.assert_array_equal(group_stats.touching(agents, boxes, delivered),
                                      _touching_reference(agents, boxes, delivered))
