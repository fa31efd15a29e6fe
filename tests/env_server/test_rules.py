"""Every step rule of docs/ENVIRONMENT.md on a hand-made ASCII map (agents numbered in reading order)."""

from __future__ import annotations

import numpy as np
import pytest

from env_server.ascii_map import parse_ascii
from env_server.constants import Mode
from env_server.core import BoxPushCore, StepResult

STAY, UP, DOWN, LEFT, RIGHT = range(5)

PAIR = """
#########
#.......#
#..AA...#
#..BB...#
#..BB...#
#.......#
#.......#
#...G...#
#########
"""
"""One box at anchor (3, 3), potential 3, pushers above it: agents 0 (2, 3) and 1 (2, 4)."""


def make(text: str, mode: Mode = Mode.CLOSE, max_steps: int = 50) -> BoxPushCore:
    return BoxPushCore(parse_ascii(text), n_envs=1, mode=mode, max_steps=max_steps, seed=0)


def step(core: BoxPushCore, *actions: int) -> StepResult:
    return core.step(np.array([actions], dtype=np.int64))


def agents(core: BoxPushCore) -> list[list[int]]:
    return core.state().agent_pos[0].tolist()


def boxes(core: BoxPushCore) -> list[list[int]]:
    return core.state().box_pos[0].tolist()


def reward(result: StepResult) -> float:
    return float(result.reward[0])


# ---------------------------------------------------------------------- pushing


def test_pair_push_moves_box_and_both_pushers_and_pays_potential_decrease() -> None:
    core = make(PAIR)
    assert core.state().potential[0].tolist() == [3]
    res = step(core, DOWN, DOWN)
    assert boxes(core) == [[4, 3]]
    assert agents(core) == [[3, 3], [3, 4]]
    assert reward(res) == pytest.approx(1.0)
    assert core.state().potential[0].tolist() == [2]


def test_single_push_in_close_mode_moves_nothing_and_costs_half() -> None:
    core = make(PAIR)
    res = step(core, DOWN, STAY)
    assert boxes(core) == [[3, 3]]
    assert agents(core) == [[2, 3], [2, 4]]
    assert reward(res) == pytest.approx(-0.5)


def test_single_push_penalty_while_the_partner_walks_away() -> None:
    core = make(PAIR)
    res = step(core, STAY, UP)
    assert reward(res) == 0.0
    res = step(core, DOWN, RIGHT)
    assert boxes(core) == [[3, 3]]
    assert agents(core) == [[2, 3], [1, 5]]  # agent 1 walked up, then right
    assert reward(res) == pytest.approx(-0.5)


def test_single_push_in_normal_mode_moves_box_and_only_its_pusher() -> None:
    core = make(PAIR, mode=Mode.NORMAL)
    res = step(core, DOWN, STAY)
    assert boxes(core) == [[4, 3]]
    assert agents(core) == [[3, 3], [2, 4]]
    assert reward(res) == pytest.approx(1.0)


def test_pair_push_in_normal_mode_moves_both_pushers() -> None:
    core = make(PAIR, mode=Mode.NORMAL)
    step(core, DOWN, DOWN)
    assert boxes(core) == [[4, 3]]
    assert agents(core) == [[3, 3], [3, 4]]


def test_potential_increase_pays_minus_point_two() -> None:
    # pushers below the box push it up, away from the goal at the bottom
    core = make(
        """
        #########
        #.......#
        #.......#
        #..BB...#
        #..BB...#
        #..AA...#
        #.......#
        #...G...#
        #########
        """.replace(" ", "")
    )
    res = step(core, UP, UP)
    assert boxes(core) == [[2, 3]]
    assert agents(core) == [[4, 3], [4, 4]]
    assert reward(res) == pytest.approx(-0.2)


WALL_AHEAD = """
##########
#........#
#..AA....#
#..BB....#
#..BB....#
#..##....#
#........#
#.G......#
##########
"""


def test_push_into_wall_moves_nothing_and_costs_nothing() -> None:
    core = make(WALL_AHEAD)
    res = step(core, DOWN, DOWN)
    assert boxes(core) == [[3, 3]]
    assert agents(core) == [[2, 3], [2, 4]]
    assert reward(res) == 0.0


BOX_AHEAD = """
##########
#........#
#..AA....#
#..BB....#
#..BB....#
#..BB....#
#..BB....#
#........#
#......G.#
##########
"""


def test_push_into_another_box_moves_nothing() -> None:
    core = make(BOX_AHEAD)
    res = step(core, DOWN, DOWN)
    assert boxes(core) == [[3, 3], [5, 3]]
    assert agents(core) == [[2, 3], [2, 4]]
    assert reward(res) == 0.0


def test_push_into_a_cell_an_agent_leaves_in_the_same_step_moves_nothing() -> None:
    # agent 2 stands where the box would enter and steps away: the box needs free cells at the start
    core = make(
        """
        #########
        #.......#
        #..AA...#
        #..BB...#
        #..BB...#
        #...A...#
        #.......#
        #...G...#
        #########
        """.replace(" ", "")
    )
    step(core, DOWN, DOWN, RIGHT)
    assert boxes(core) == [[3, 3]]
    assert agents(core) == [[2, 3], [2, 4], [5, 5]]


def test_push_attempts_in_two_directions_cancel_the_move_and_each_single_pays() -> None:
    # agents 0, 1 push down together; agent 2 pushes right from the box's left side
    core = make(
        """
        #########
        #.......#
        #..AA...#
        #.ABB...#
        #..BB...#
        #.......#
        #.......#
        #...G...#
        #########
        """.replace(" ", "")
    )
    res = step(core, DOWN, DOWN, RIGHT)
    assert boxes(core) == [[3, 3]]
    assert agents(core) == [[2, 3], [2, 4], [3, 2]]
    assert reward(res) == pytest.approx(-0.5)  # the lone push to the right


def test_push_attempts_in_two_directions_cancel_the_move_in_normal_mode() -> None:
    core = make(
        """
        #########
        #.......#
        #..A....#
        #.ABB...#
        #..BB...#
        #.......#
        #.......#
        #...G...#
        #########
        """.replace(" ", ""),
        mode=Mode.NORMAL,
    )
    res = step(core, DOWN, RIGHT)
    assert boxes(core) == [[3, 3]]
    assert reward(res) == 0.0


TWO_BOXES_ONE_CELL = """
#########
#.......#
#ABB....#
#ABB....#
#...BB..#
#...BB..#
#...AA..#
#......G#
#########
"""
"""Box 0 at (2, 2) pushed right enters (2, 4), (3, 4); box 1 at (4, 4) pushed up enters (3, 4), (3, 5)."""


def test_two_boxes_entering_a_common_cell_both_stay() -> None:
    core = make(TWO_BOXES_ONE_CELL)
    res = step(core, RIGHT, RIGHT, UP, UP)
    assert boxes(core) == [[2, 2], [4, 4]]
    assert agents(core) == [[2, 1], [3, 1], [6, 4], [6, 5]]
    assert reward(res) == 0.0


def test_one_box_moves_when_the_other_is_not_pushed() -> None:
    core = make(TWO_BOXES_ONE_CELL)
    step(core, RIGHT, RIGHT, UP, STAY)
    assert boxes(core) == [[2, 3], [4, 4]]
    assert agents(core) == [[2, 2], [3, 2], [6, 4], [6, 5]]


def test_a_box_blocked_by_a_wall_does_not_cancel_a_box_entering_the_same_cell() -> None:
    # box 1 at (4, 4) pushed up would enter (3, 4) too, but its other target (3, 5) is wall
    core = make(
        """
        #########
        #.......#
        #ABB....#
        #ABB.#..#
        #...BB..#
        #...BB..#
        #...AA..#
        #......G#
        #########
        """.replace(" ", "")
    )
    step(core, RIGHT, RIGHT, UP, UP)
    assert boxes(core) == [[2, 3], [4, 4]]


# ---------------------------------------------------------------------- delivery, termination


DELIVERY = """
#########
#.......#
#..AA...#
#..BB...#
#..BB...#
#...G...#
#.......#
#...A...#
#########
"""


def test_delivery_removes_the_box_pays_ten_plus_one_and_terminates() -> None:
    core = make(DELIVERY)
    res = step(core, DOWN, DOWN, STAY)
    state = core.state()
    assert state.delivered[0].tolist() == [True]
    assert state.box_pos[0].tolist() == [[4, 3]]  # last anchor kept
    assert state.potential[0].tolist() == [0]
    assert reward(res) == pytest.approx(11.0)
    assert res.terminated.tolist() == [True] and res.success.tolist() == [True]
    assert res.reach_rate.tolist() == [1.0] and res.steps.tolist() == [1]
    # the delivered box's cells are free at once: agent 2 walks into its footprint
    step(core, STAY, STAY, UP)
    step(core, STAY, STAY, UP)
    assert agents(core)[2] == [5, 4]
    assert core.observe().box_mask[0].sum() == 0


def test_delivering_one_of_two_boxes_does_not_terminate() -> None:
    core = make(
        """
        ###########
        #.........#
        #..AA.....#
        #..BB.....#
        #..BB.....#
        #...G.....#
        #......BB.#
        #......BB.#
        #.........#
        ###########
        """.replace(" ", "")
    )
    res = step(core, DOWN, DOWN)
    assert core.state().delivered[0].tolist() == [True, False]
    assert res.terminated.tolist() == [False]
    assert res.reach_rate.tolist() == [0.5]


def test_truncation_at_the_step_limit() -> None:
    core = make(PAIR, max_steps=3)
    flags = [step(core, STAY, STAY).truncated[0] for _ in range(3)]
    assert flags == [False, False, True]


# ---------------------------------------------------------------------- movement conflicts


OPEN = """
###########
#.........#
#.........#
#.........#
#.........#
#.........#
#......BB.#
#......BB.#
#G........#
###########
"""


def open_with(cells: list[tuple[int, int]], mode: Mode = Mode.CLOSE) -> BoxPushCore:
    rows = [list(line) for line in OPEN.strip().splitlines()]
    for r, c in cells:
        rows[r][c] = "A"
    return make("\n".join("".join(row) for row in rows), mode=mode)


def test_two_agents_targeting_one_cell_both_stay() -> None:
    core = open_with([(2, 2), (2, 4)])
    step(core, RIGHT, LEFT)
    assert agents(core) == [[2, 2], [2, 4]]


def test_two_agents_swapping_both_stay() -> None:
    core = open_with([(2, 2), (2, 3)])
    step(core, RIGHT, LEFT)
    assert agents(core) == [[2, 2], [2, 3]]


def test_an_agent_follows_into_a_cell_vacated_in_the_same_step() -> None:
    core = open_with([(2, 2), (2, 3), (2, 4)])
    step(core, RIGHT, RIGHT, RIGHT)
    assert agents(core) == [[2, 3], [2, 4], [2, 5]]


def test_an_agent_does_not_follow_an_agent_that_stays() -> None:
    core = open_with([(2, 2), (2, 3)])
    step(core, RIGHT, STAY)
    assert agents(core) == [[2, 2], [2, 3]]


def test_a_blocked_chain_stays_entirely() -> None:
    # the head walks into the right border wall
    core = open_with([(2, 7), (2, 8), (2, 9)])
    step(core, RIGHT, RIGHT, RIGHT)
    assert agents(core) == [[2, 7], [2, 8], [2, 9]]


def test_a_chain_whose_head_shares_its_target_stays_entirely() -> None:
    # agents 0 -> 1 -> (2, 4) and agent 2 also targets (2, 4) from below
    core = open_with([(2, 2), (2, 3), (3, 4)])
    step(core, RIGHT, RIGHT, UP)
    assert agents(core) == [[2, 2], [2, 3], [3, 4]]


def test_a_rotation_cycle_stays_entirely() -> None:
    # 2x2 block: (2,2) right, (2,3) down, (3,3) left, (3,2) up
    core = open_with([(2, 2), (2, 3), (3, 2), (3, 3)])
    step(core, RIGHT, DOWN, UP, LEFT)
    assert agents(core) == [[2, 2], [2, 3], [3, 2], [3, 3]]


def test_a_rotation_cycle_of_six_stays_entirely() -> None:
    # 2x3 ring: top row right, right column down, bottom row left, left column up
    cells = [(2, 2), (2, 3), (2, 4), (3, 2), (3, 3), (3, 4)]
    core = open_with(cells)
    step(core, RIGHT, RIGHT, DOWN, UP, LEFT, LEFT)
    assert agents(core) == [list(c) for c in cells]


def test_an_agent_follows_a_pusher_whose_box_moves() -> None:
    core = make(
        """
        #########
        #...A...#
        #..AA...#
        #..BB...#
        #..BB...#
        #.......#
        #.......#
        #...G...#
        #########
        """.replace(" ", "")
    )
    step(core, DOWN, DOWN, DOWN)
    assert boxes(core) == [[4, 3]]
    assert agents(core) == [[2, 4], [3, 3], [3, 4]]


def test_an_agent_does_not_follow_a_pusher_whose_box_stays() -> None:
    core = make(PAIR.replace("#.......#\n#..AA", "#...A...#\n#..AA", 1))
    step(core, DOWN, DOWN, STAY)  # agent 1 pushes alone (agent 2 stays): nothing moves
    assert agents(core) == [[1, 4], [2, 3], [2, 4]]


def test_an_agent_walking_into_a_box_destination_stays_while_the_box_moves() -> None:
    # agent 2 at (5, 2) walks right into (5, 3), one of the cells the box enters
    core = make(
        """
        #########
        #.......#
        #..AA...#
        #..BB...#
        #..BB...#
        #.A.....#
        #.......#
        #...G...#
        #########
        """.replace(" ", "")
    )
    step(core, DOWN, DOWN, RIGHT)
    assert boxes(core) == [[4, 3]]
    assert agents(core) == [[3, 3], [3, 4], [5, 2]]


def test_an_agent_walking_into_a_box_stays() -> None:
    # agent 2 pushes the box alone from below in close mode: nothing moves
    core = make(PAIR.replace("#.......#\n#.......#\n#...G", "#...A...#\n#.......#\n#...G", 1))
    res = step(core, STAY, STAY, UP)
    assert agents(core)[2] == [5, 4]
    assert reward(res) == pytest.approx(-0.5)
