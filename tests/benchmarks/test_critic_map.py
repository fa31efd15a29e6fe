"""benchmarks/critic_map.py: the free cells it visits, and its maps on a policy with a known answer."""

from __future__ import annotations

import numpy as np

from tests.benchmarks.scripts import load_script
from tests.tiny import always_up_policy

critic_map = load_script("critic_map")


def test_starts_are_the_floor_cells_off_the_box_and_the_fixed_agent() -> None:
    walls = np.ones((5, 6), bool)
    walls[1:4, 1:5] = False  # 3 x 4 floor
    cells = critic_map.starts(walls, (1, 1), (3, 4))
    assert len(cells) == 12 - 4 - 1
    assert (1, 1) not in cells and (2, 2) not in cells and (3, 4) not in cells and (3, 1) in cells


def test_an_always_up_team_succeeds_exactly_from_below_its_push_cell() -> None:
    # The actor always picks "up". Box (3, 3) in close-1b2a-10 (goal (2, 4)): one joint push up delivers it.
    # Agent 1 stands on the push cell (5, 4); agent 0 delivers it from (5, 3) at once, and from any cell below
    # (5, 3) after walking up (agent 1's lone pushes meanwhile cost -0.5 each); from every other cell never.
    policy = always_up_policy()
    maps = critic_map.measure(policy, "close-1b2a-10", 0, (3, 3), (5, 4), moving=0, copies=2, gamma=0.99)
    free = ~np.isnan(maps["success"])
    assert free.sum() == 64 - 4 - 1  # the 8 x 8 room's floor less the box and the fixed agent
    below = np.zeros_like(free)
    below[5:9, 3] = True
    assert (maps["success"][below] == 1).all() and (maps["success"][free & ~below] == 0).all()
    mc = maps["mc_return"]
    assert mc[5, 3] > mc[6, 3] > mc[7, 3] > mc[8, 3] > 0 and (mc[free & ~below] < 0).all()
    open_above = free.copy()
    open_above[1] = False  # row 1 lies under the wall: up is masked out there (model.mask_wall_moves)
    assert (maps["leader_action"][open_above] == 1).all() and (maps["leader_prob"][open_above] > 0.99).all()
    assert np.isfinite(maps["value"][free]).all() and np.isnan(maps["value"][~free]).all()
