"""Map generators: determinism, borders, connectivity, loops, goal placement, bad input."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from env_server.constants import UNREACHABLE
from env_server.errors import BoxPushError
from env_server.maps import floor_components, goal_candidates, open_map, place_goals, prim_maze
from env_server.potential import anchor_fits, box_potential


def _rng(seed: int) -> np.random.Generator:
    return np.random.default_rng(seed)


def _goal_mask(walls: np.ndarray, goals: np.ndarray) -> np.ndarray:
    mask = np.zeros(walls.shape, dtype=bool)
    mask[goals[:, 0], goals[:, 1]] = True
    return mask


def _components_reference(passable: np.ndarray, neighbours: tuple[tuple[int, int], ...]) -> int:
    """Number of connected components of the True cells, by plain BFS."""
    h, w = passable.shape
    seen = np.zeros_like(passable)
    count = 0
    for r in range(h):
        for c in range(w):
            if not passable[r, c] or seen[r, c]:
                continue
            count += 1
            seen[r, c] = True
            queue = deque([(r, c)])
            while queue:
                cr, cc = queue.popleft()
                for dr, dc in neighbours:
                    nr, nc = cr + dr, cc + dc
                    if 0 <= nr < h and 0 <= nc < w and passable[nr, nc] and not seen[nr, nc]:
                        seen[nr, nc] = True
                        queue.append((nr, nc))
    return count


FOUR = ((-1, 0), (1, 0), (0, -1), (0, 1))
EIGHT = FOUR + ((-1, -1), (-1, 1), (1, -1), (1, 1))


def _floor_holes(walls: np.ndarray) -> int:
    """Independent cycles of a connected floor: wall pieces (8-connected) not joined to the border."""
    return _components_reference(walls, EIGHT) - 1


def _border_is_wall(walls: np.ndarray) -> bool:
    return bool(walls[0].all() and walls[-1].all() and walls[:, 0].all() and walls[:, -1].all())


# ---------------------------------------------------------------- prim_maze


@pytest.mark.parametrize("size", [(30, 30), (31, 47), (12, 9)])
def test_maze_is_deterministic_under_its_seed(size: tuple[int, int]) -> None:
    a = prim_maze(*size, loop_fraction=0.3, rng=_rng(5))
    b = prim_maze(*size, loop_fraction=0.3, rng=_rng(5))
    c = prim_maze(*size, loop_fraction=0.3, rng=_rng(6))
    assert a.dtype == np.bool_ and a.shape == size
    assert np.array_equal(a, b)
    if min(size) >= 30:
        assert not np.array_equal(a, c)


@pytest.mark.parametrize(
    ("height", "width", "corridor", "thickness"),
    [(30, 30, 4, 1), (33, 41, 3, 2), (29, 29, 2, 1), (40, 35, 6, 1)],
)
def test_maze_has_wall_border_and_padding(height: int, width: int, corridor: int, thickness: int) -> None:
    walls = prim_maze(height, width, corridor_width=corridor, wall_thickness=thickness, loop_fraction=0.2, rng=_rng(0))
    assert _border_is_wall(walls)
    pitch = corridor + thickness
    used_rows = thickness + (height - thickness) // pitch * pitch
    used_cols = thickness + (width - thickness) // pitch * pitch
    floor_rows = np.flatnonzero((~walls).any(axis=1))
    floor_cols = np.flatnonzero((~walls).any(axis=0))
    # The lattice is centred: floor spans exactly the rooms, the leftover rows/columns are wall.
    assert floor_rows[-1] - floor_rows[0] + 1 == used_rows - 2 * thickness
    assert floor_cols[-1] - floor_cols[0] + 1 == used_cols - 2 * thickness
    assert floor_rows[0] == (height - used_rows) // 2 + thickness


@pytest.mark.parametrize("corridor", [2, 3, 4, 5])
@pytest.mark.parametrize("loops", [0.0, 0.5, 1.0])
def test_maze_floor_is_connected(corridor: int, loops: float) -> None:
    for seed in range(3):
        walls = prim_maze(30, 30, corridor_width=corridor, loop_fraction=loops, rng=_rng(seed))
        assert _components_reference(~walls, FOUR) == 1


def test_maze_rooms_have_the_corridor_width() -> None:
    walls = prim_maze(30, 30, corridor_width=4, loop_fraction=0.0, rng=_rng(1))
    top, left = 2, 2  # 30 = 1 + 5 rooms * 5 + 4 leftover, centred: 2 extra wall rows above
    # Room (0, 0): a 4x4 floor block inside walls of thickness 1, the post at its corner wall.
    assert not walls[top + 1 : top + 5, left + 1 : left + 5].any()
    assert walls[top, left : left + 6].all() and walls[top + 5, left + 5]


def test_maze_without_loops_is_a_spanning_tree() -> None:
    for seed in range(5):
        walls = prim_maze(30, 30, loop_fraction=0.0, rng=_rng(seed))
        assert _floor_holes(walls) == 0


@pytest.mark.parametrize("loops", [0.1, 0.25, 0.5, 1.0])
def test_maze_loop_openings_make_exactly_that_many_cycles(loops: float) -> None:
    # 30x30 with corridors of 4: 5x5 rooms, 40 walls between rooms, 24 in the tree, 16 left.
    walls = prim_maze(30, 30, corridor_width=4, loop_fraction=loops, rng=_rng(3))
    assert _floor_holes(walls) == round(loops * 16) > 0


def test_maze_boxes_reach_goals_from_most_anchors() -> None:
    for seed in range(5):
        rng = _rng(seed)
        walls = prim_maze(30, 30, corridor_width=4, loop_fraction=0.25, rng=rng)
        goals = place_goals(walls, 4, rng)
        potential = box_potential(walls, _goal_mask(walls, goals))
        fits = anchor_fits(walls)
        reachable = (potential < UNREACHABLE).sum() / fits.sum()
        assert reachable > 0.7, f"seed {seed}: only {reachable:.0%} of anchors reach a goal"


def test_single_room_maze_is_one_open_room() -> None:
    walls = prim_maze(6, 6, corridor_width=4, loop_fraction=0.5, rng=_rng(0))
    assert not walls[1:5, 1:5].any() and _border_is_wall(walls)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"corridor_width": 1}, "corridor_width must be at least 2"),
        ({"wall_thickness": 0}, "wall_thickness must be at least 1"),
        ({"loop_fraction": 1.5}, "loop_fraction must be in [0, 1]"),
        ({"loop_fraction": -0.1}, "loop_fraction must be in [0, 1]"),
    ],
)
def test_maze_rejects_bad_parameters(kwargs: dict[str, float], message: str) -> None:
    args: dict = {"corridor_width": 4, "wall_thickness": 1, "loop_fraction": 0.2} | kwargs
    with pytest.raises(BoxPushError, match=message.replace("[", r"\[").replace("]", r"\]")):
        prim_maze(30, 30, rng=_rng(0), **args)


def test_maze_too_small_for_one_room_is_rejected() -> None:
    with pytest.raises(BoxPushError, match=r"cannot hold one room of corridor_width=4 .* at least 6x6"):
        prim_maze(5, 30, loop_fraction=0.0, rng=_rng(0))


def test_large_maze_has_the_expected_room_count() -> None:
    walls = prim_maze(300, 300, loop_fraction=0.0, rng=_rng(0))
    assert _border_is_wall(walls)
    labels, sizes = floor_components(walls)
    # 59x59 rooms of 16 cells plus 59*59-1 tree openings of 4 cells each: all one component.
    assert len(sizes) == 1
    assert sizes[0] == 59 * 59 * 16 + (59 * 59 - 1) * 4


# ---------------------------------------------------------------- open_map


@pytest.mark.parametrize("density", [0.0, 0.1, 0.3])
def test_open_map_border_density_and_connected_floor(density: float) -> None:
    for seed in range(3):
        walls = open_map(30, 40, obstacle_density=density, rng=_rng(seed))
        assert walls.shape == (30, 40) and _border_is_wall(walls)
        assert _components_reference(~walls, FOUR) == 1
        interior = walls[1:-1, 1:-1].mean()
        assert density <= interior <= density + 0.1


def test_open_map_is_deterministic_under_its_seed() -> None:
    a = open_map(50, 50, obstacle_density=0.15, rng=_rng(2))
    assert np.array_equal(a, open_map(50, 50, obstacle_density=0.15, rng=_rng(2)))
    assert not np.array_equal(a, open_map(50, 50, obstacle_density=0.15, rng=_rng(3)))


def test_open_map_rejects_bad_density() -> None:
    with pytest.raises(BoxPushError, match=r"obstacle_density must be in \[0, 1\), got 1.0"):
        open_map(30, 30, obstacle_density=1.0, rng=_rng(0))


# ---------------------------------------------------------------- goals


def _goal_candidates_reference(walls: np.ndarray) -> np.ndarray:
    """Loop version of the definition: a box can be pushed onto an anchor covering the cell."""
    h, w = walls.shape

    def fits(r: int, c: int) -> bool:
        return 0 <= r and 0 <= c and r + 1 < h and c + 1 < w and not walls[r : r + 2, c : c + 2].any()

    def floor(r: int, c: int) -> bool:
        return 0 <= r < h and 0 <= c < w and not walls[r, c]

    def enterable(r: int, c: int) -> bool:
        if not fits(r, c):
            return False
        for dr, dc in FOUR:
            pr, pc = r - dr, c - dc  # the box comes from here
            if not fits(pr, pc):
                continue
            if dr != 0:
                row = pr + 2 if dr < 0 else pr - 1
                if floor(row, pc) and floor(row, pc + 1):
                    return True
            else:
                col = pc + 2 if dc < 0 else pc - 1
                if floor(pr, col) and floor(pr + 1, col):
                    return True
        return False

    out = np.zeros((h, w), dtype=bool)
    for r in range(h):
        for c in range(w):
            out[r, c] = any(enterable(r - a, c - b) for a in (0, 1) for b in (0, 1))
    return out


def test_goal_candidates_match_the_loop_reference() -> None:
    for seed in range(4):
        rng = _rng(seed)
        walls = rng.random((14, 17)) < 0.25
        walls[0] = walls[-1] = walls[:, 0] = walls[:, -1] = True
        assert np.array_equal(goal_candidates(walls), _goal_candidates_reference(walls))
    maze = prim_maze(20, 25, corridor_width=3, loop_fraction=0.3, rng=_rng(9))
    assert np.array_equal(goal_candidates(maze), _goal_candidates_reference(maze))


def test_goals_are_distinct_reachable_and_deterministic() -> None:
    walls = prim_maze(100, 100, loop_fraction=0.25, rng=_rng(0))
    goals = place_goals(walls, 16, _rng(1))
    assert goals.dtype == np.int16 and goals.shape == (16, 2)
    assert len({tuple(g) for g in goals.tolist()}) == 16
    assert goal_candidates(walls)[goals[:, 0], goals[:, 1]].all()
    assert np.array_equal(goals, place_goals(walls, 16, _rng(1)))
    potential = box_potential(walls, _goal_mask(walls, goals))
    for r, c in goals.tolist():
        # Each goal is covered by an anchor that a push from a neighbouring anchor enters.
        around = potential[max(r - 2, 0) : r + 2, max(c - 2, 0) : c + 2]
        assert (around == 1).any()


def test_goals_are_spread_one_per_tile() -> None:
    walls = open_map(30, 30, obstacle_density=0.0, rng=_rng(0))
    for seed in range(5):
        goals = place_goals(walls, 4, _rng(seed)).astype(int)
        quadrants = {(r * 2 // 30, c * 2 // 30) for r, c in goals.tolist()}
        assert len(quadrants) == 4


def test_goals_top_up_when_few_tiles_hold_candidates() -> None:
    walls = np.ones((20, 20), dtype=bool)
    walls[1:5, 1:19] = False  # one 4-row strip: most tiles are empty
    goals = place_goals(walls, 9, _rng(0))
    assert len({tuple(g) for g in goals.tolist()}) == 9
    assert goal_candidates(walls)[goals[:, 0], goals[:, 1]].all()


def test_too_many_goals_is_rejected() -> None:
    walls = np.ones((6, 6), dtype=bool)
    walls[1:5, 1:5] = False
    with pytest.raises(BoxPushError, match=r"only 16 cells onto which a box can be pushed, fewer than n_goals=17"):
        place_goals(walls, 17, _rng(0))


# ---------------------------------------------------------------- components


def test_floor_components_match_the_reference() -> None:
    for seed in range(4):
        walls = _rng(seed).random((25, 31)) < 0.45
        labels, sizes = floor_components(walls)
        assert len(sizes) == _components_reference(~walls, FOUR)
        assert (labels[walls] == -1).all() and sizes.sum() == (~walls).sum()
        assert np.array_equal(np.bincount(labels[~walls]), sizes)
        # Labels follow reading order of each component's first cell.
        firsts = [int(np.flatnonzero(labels.reshape(-1) == k)[0]) for k in range(len(sizes))]
        assert firsts == sorted(firsts)
