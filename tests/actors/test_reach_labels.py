"""actors.reach_labels: a hand-computed map, a loop-based reference on random states, and the probe's use."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from actors.probe import ProbeConfig, ProbeWorker
from actors.reach_labels import push_sides, reach_labels, reach_steps, walking_distances
from env_server.ascii_map import parse_ascii
from env_server.constants import Mode
from env_server.potential import box_potential
from env_server.state import EnvState
from learner.config import ConfigError
from learner.grouping import neighbour_pairs

# A box below its goal: the only goal-ward side is the push up, from the two cells under the box.
ROOM = """
##########
#...GG...#
#........#
#...BB...#
#...BB...#
#........#
#A......A#
#........#
##########
"""


def room() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    layout = parse_ascii(ROOM)
    potential = box_potential(layout.walls, layout.goal_mask)
    return layout.walls, potential, layout.agents.astype(np.int64), layout.boxes.astype(np.int64), np.zeros(1, bool)


# ---------------------------------------------------------------------- reference


def ref_distance(walls: np.ndarray, blocked: set[tuple[int, int]], start: tuple[int, int]) -> dict:
    seen = {start: 0}
    todo = deque([start])
    while todo:
        r, c = todo.popleft()
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            cell = (r + dr, c + dc)
            inside = 0 <= cell[0] < walls.shape[0] and 0 <= cell[1] < walls.shape[1]
            if inside and not walls[cell] and cell not in blocked and cell not in seen:
                seen[cell] = seen[(r, c)] + 1
                todo.append(cell)
    return seen


def ref_reach(walls, potential, agents, boxes, delivered, pairs, horizon, gamma) -> np.ndarray:
    """Every side of every box tried by hand: fits, free pushers, falling potential, then the best pairing."""
    h, w = walls.shape
    footprint = lambda r, c: {(r, c), (r, c + 1), (r + 1, c), (r + 1, c + 1)}  # noqa: E731
    fits = lambda r, c: 0 <= r < h - 1 and 0 <= c < w - 1 and not any(walls[p] for p in footprint(r, c))  # noqa: E731
    blocked = set().union(*[footprint(*b) for b, d in zip(boxes.tolist(), delivered) if not d] or [set()])
    dist = [ref_distance(walls, blocked, tuple(a)) for a in agents.tolist()]
    sides = []
    for (r, c), done in zip(boxes.tolist(), delivered):
        if done:
            continue
        for dr, dc, cells in (
            (-1, 0, [(r + 2, c), (r + 2, c + 1)]), (1, 0, [(r - 1, c), (r - 1, c + 1)]),
            (0, -1, [(r, c + 2), (r + 1, c + 2)]), (0, 1, [(r, c - 1), (r + 1, c - 1)]),
        ):
            inside = all(0 <= p[0] < h and 0 <= p[1] < w for p in cells)
            if fits(r + dr, c + dc) and inside and not any(walls[p] for p in cells):
                if potential[r + dr, c + dc] < potential[r, c]:
                    sides.append(cells)
    out = np.zeros(len(pairs), dtype=np.float32)
    for k, (i, j) in enumerate(pairs.tolist()):
        best = None
        for p1, p2 in sides:
            for a, b in ((p1, p2), (p2, p1)):
                if a in dist[i] and b in dist[j]:
                    m = max(dist[i][a], dist[j][b])
                    best = m if best is None else min(best, m)
        if best is not None and best <= horizon:
            out[k] = gamma**best
    return out


# ---------------------------------------------------------------------- tests


def test_the_hand_computed_room() -> None:
    walls, potential, agents, boxes, delivered = room()
    # agents at (6, 1) and (6, 8); the up side's pusher cells are (5, 4) and (5, 5)
    sides = push_sides(walls, potential, boxes, delivered)
    np.testing.assert_array_equal(sides, [[5, 4, 5, 5]])
    dist = walking_distances(walls, boxes, delivered, agents, horizon=10)  # [2, 21, 21]
    at = lambda i, r, c: dist[i, r - agents[i, 0] + 10, c - agents[i, 1] + 10]  # noqa: E731
    assert at(0, 5, 4) == 4 and at(0, 5, 5) == 5 and at(1, 5, 5) == 4 and at(1, 5, 4) == 5
    assert at(0, 3, 4) == 11  # a box cell: never reached, horizon + 1
    assert at(0, 1, 4) == 8  # around the box: (6, 1) -> (1, 4) is 5 + 3
    pairs = np.array([[0, 1]])
    np.testing.assert_array_equal(reach_steps(dist, agents, sides, pairs, 10), [4])  # 0 left cell, 1 right: 4 each
    got = reach_labels(walls, potential, agents, boxes, delivered, pairs, 4, 0.9)
    np.testing.assert_allclose(got, [0.9**4], rtol=1e-6)
    np.testing.assert_array_equal(reach_labels(walls, potential, agents, boxes, delivered, pairs, 3, 0.9), [0.0])
    # both at the pusher cells: m = 0, the label is 1
    at_box = np.array([[5, 4], [5, 5]])
    got = reach_labels(walls, potential, at_box, boxes, delivered, pairs, 2, 0.9)
    np.testing.assert_allclose(got, [1.0], rtol=1e-6)
    # a delivered box offers no side
    assert push_sides(walls, potential, boxes, np.ones(1, bool)).shape == (0, 4)
    assert reach_steps(dist, agents, np.zeros((0, 4), np.int64), pairs, 10).tolist() == [11]  # beyond: h + 1


def test_a_box_against_a_wall_offers_only_the_sides_it_can_be_pushed_from() -> None:
    walls, potential, agents, _, delivered = room()
    # in the top-left corner: every push needs a pusher cell or a destination in the wall
    assert push_sides(walls, potential, np.array([[1, 1]]), delivered).shape == (0, 4)
    # along the top wall beside the goal: only the push left, from the two cells on its right
    np.testing.assert_array_equal(push_sides(walls, potential, np.array([[1, 6]]), delivered), [[1, 8, 2, 8]])


@pytest.mark.parametrize("seed", range(20))
def test_reach_labels_match_the_loop_reference_on_random_states(seed: int) -> None:
    rng = np.random.default_rng(seed)
    h, w = 12, 13
    walls = np.zeros((h, w), bool)
    walls[0], walls[-1], walls[:, 0], walls[:, -1] = True, True, True, True
    walls[rng.integers(1, h - 1, 10), rng.integers(1, w - 1, 10)] = True
    goal = np.zeros((h, w), bool)
    goal[1, 5:7] = True
    walls[1, 5:7] = False
    potential = box_potential(walls, goal)
    free = [(r, c) for r in range(h) for c in range(w) if not walls[r, c]]
    boxes, taken = [], set()
    for _ in range(3):
        for _ in range(100):
            r, c = int(rng.integers(1, h - 2)), int(rng.integers(1, w - 2))
            cells = {(r, c), (r, c + 1), (r + 1, c), (r + 1, c + 1)}
            if not any(walls[p] for p in cells) and not cells & taken:
                boxes.append((r, c))
                taken |= cells
                break
    spots = [p for p in free if p not in taken]
    agents = np.array([spots[k] for k in rng.choice(len(spots), 6, replace=False)], dtype=np.int64)
    boxes_arr = np.array(boxes, dtype=np.int64).reshape(-1, 2)
    delivered = rng.random(len(boxes)) < 0.3
    pairs = np.array([(i, j) for i in range(6) for j in range(i + 1, 6)])
    for horizon in (1, 3, 6, 30):
        got = reach_labels(walls, potential, agents, boxes_arr, delivered, pairs, horizon, 0.8)
        expected = ref_reach(walls, potential, agents, boxes_arr, delivered, pairs, horizon, 0.8)
        np.testing.assert_allclose(got, expected, rtol=1e-6)


def test_horizon_zero_turns_the_labels_off_and_bad_horizons_are_refused() -> None:
    walls, potential, _, boxes, delivered = room()
    at_box = np.array([[5, 4], [5, 5]])
    assert reach_labels(walls, potential, at_box, boxes, delivered, np.array([[0, 1]]), 0, 0.9)[0] == 0.0
    with pytest.raises(ConfigError, match="horizon"):
        walking_distances(walls, boxes, delivered, at_box, -1)
    with pytest.raises(ValueError):
        ProbeConfig(reach_horizon=-1)


def test_the_probe_labels_an_approaching_pair_only_with_a_reach_horizon() -> None:
    layout = parse_ascii(ROOM)
    # the two agents three and four steps from the pusher cells, within distance 3 of each other
    state = EnvState(
        agent_pos=np.array([[6, 3], [6, 5]], np.int16), box_pos=layout.boxes.astype(np.int16),
        delivered=np.zeros(1, bool), last_action=np.zeros(2, np.int8), t=0,
    )
    stay = np.zeros(2, np.int8)
    assert neighbour_pairs(state.agent_pos[None], 3.0).tolist() == [[0, 1]]
    plain = ProbeWorker(layout, ProbeConfig(), mode=Mode.CLOSE).step_labels(state, stay)
    reach = ProbeWorker(layout, ProbeConfig(reach_horizon=4), mode=Mode.CLOSE).step_labels(state, stay)
    assert plain.related.tolist() == [0.0]
    # 0 -> (5, 4): up 1 and right 1 = 2 steps; 1 -> (5, 5): 1 step up; crossed is worse: m = 2
    np.testing.assert_allclose(reach.related, [0.9**2], rtol=1e-6)
    np.testing.assert_array_equal(reach.affect, plain.affect)
