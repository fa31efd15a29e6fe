"""env_server.capacity: the greedy packing of box starts against a loop reference, and the capacity check."""

from __future__ import annotations

import numpy as np
import pytest

from env_server.capacity import check_capacity, greedy_packing
from env_server.constants import BOX_SIZE, UNREACHABLE
from env_server.errors import BoxPushError
from env_server.layout import Layout
from env_server.potential import box_potential


def test_capacity_counts_only_boxes_that_can_reach_a_goal() -> None:
    # Two rooms, only the left one holds a goal: the right room's anchors do not count.
    walls = np.ones((6, 13), dtype=bool)
    walls[1:5, 1:6] = False
    walls[1:5, 7:12] = False
    goals = np.array([[1, 1]], dtype=np.int16)
    potential = box_potential(walls, Layout(walls=walls, goals=goals, n_agents=1, n_boxes=1).goal_mask)
    startable = (potential > 0) & (potential < UNREACHABLE)
    assert not startable[:, 7:].any()  # the right room cannot reach the goal
    # In the left room only anchors (1..2, 1..3) reach the goal; packing in reading order takes
    # (1, 2) and then nothing fits beside it (a lower bound: (1, 3) with (2, 1) would be two).
    assert startable.sum() > 1 and greedy_packing(startable) == 1
    check_capacity(Layout(walls=walls, goals=goals, n_agents=2, n_boxes=1), potential)
    with pytest.raises(BoxPushError, match=r"room for 1 non-overlapping boxes that can reach a goal, n_boxes=2"):
        check_capacity(Layout(walls=walls, goals=goals, n_agents=2, n_boxes=2), potential)


def _greedy_packing_reference(startable: np.ndarray) -> tuple[int, np.ndarray]:
    h, w = startable.shape
    covered = np.zeros((h + 1, w + 1), dtype=bool)
    count = 0
    for r in range(h):
        for c in range(w):
            if startable[r, c] and not covered[r : r + BOX_SIZE, c : c + BOX_SIZE].any():
                covered[r : r + BOX_SIZE, c : c + BOX_SIZE] = True
                count += 1
    return count, covered


def test_greedy_packing_matches_the_loop_reference() -> None:
    for seed in range(6):
        startable = np.random.default_rng(seed).random((23, 19)) < (0.2 + 0.1 * seed)
        assert greedy_packing(startable) == _greedy_packing_reference(startable)[0]
