"""Map generators of the box-pushing world: Prim mazes, open maps, goal placement.

Every generator takes a ``np.random.Generator`` and draws from it in a fixed
order, so one seed gives one map. Walls are ``bool [H, W]`` with True = wall
and the border always wall.

Why the default maze corridor is 4 cells wide: a 2x2 box moves only with its
two pushers in the two cells behind it, so in a corridor of width w a box
sliding along it can be turned into a side corridor only when the row (or
column) on the far side of the turn is floor for the pushers, and the
pushers must be able to walk past the box to get there. Width 2 lets a box
only slide straight (it fills the corridor, nobody passes it); width 3 leaves
a one-cell lane, so a box can turn but only from the one row that has floor
behind it, and a box against a dead end's corner is stuck for good. Width 4
keeps a box in the middle two rows with a lane on each side, so the pushers
get round it and it can turn either way, and pushers of different boxes can
pass each other. ``docs/ENVIRONMENT.md`` ("Maps and scenarios") gives the
measured fraction of anchors from which a box reaches a goal for widths 2 to
6 (``benchmarks/map_stats.py``): it rises with the width, steeply from 2 to
3 and by 1 to 2 points per cell after that.
"""

from __future__ import annotations

import numba
import numpy as np

from env_server.constants import BOX_SIZE
from env_server.errors import BoxPushError
from env_server.potential import anchor_fits

_MAX_OBSTACLE_SIDE = 3
"""Obstacle blocks of open maps have sides drawn uniformly from 1..3 cells."""


def prim_maze(
    height: int,
    width: int,
    *,
    corridor_width: int = 4,
    wall_thickness: int = 1,
    loop_fraction: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """A maze by randomized Prim's algorithm on a coarse lattice, with loops.

    The lattice has square rooms of ``corridor_width`` floor cells separated by
    walls ``wall_thickness`` thick; Prim's algorithm (grow a tree from a random
    room, each time opening a uniformly random wall between the tree and a room
    outside it) opens the walls of a spanning tree, then ``loop_fraction`` of
    the remaining interior walls between rooms are opened too, so the maze has
    loops. When the size is not a whole number of rooms, the lattice is
    centred and the rows and columns left over are wall.

    Returns walls bool [height, width].
    """
    _check_maze_args(height, width, corridor_width, wall_thickness, loop_fraction)
    pitch = corridor_width + wall_thickness
    ny = (height - wall_thickness) // pitch
    nx = (width - wall_thickness) // pitch
    n_rooms = ny * nx
    # Each room pushes at most 4 walls on the frontier; one uniform draw per pop.
    draws = rng.random(4 * n_rooms + 1)
    start = int(rng.integers(n_rooms))
    open_h = np.zeros((ny, max(nx - 1, 0)), dtype=np.bool_)  # wall between room (i, j) and (i, j + 1)
    open_v = np.zeros((max(ny - 1, 0), nx), dtype=np.bool_)  # wall between room (i, j) and (i + 1, j)
    _prim_tree(ny, nx, start, draws, open_h, open_v)
    closed = np.concatenate([np.flatnonzero(~open_h), open_h.size + np.flatnonzero(~open_v)])
    n_loops = int(round(loop_fraction * len(closed)))
    if n_loops:
        extra = rng.choice(closed, size=n_loops, replace=False)
        open_h.reshape(-1)[extra[extra < open_h.size]] = True
        open_v.reshape(-1)[extra[extra >= open_h.size] - open_h.size] = True
    return _carve(height, width, corridor_width, wall_thickness, open_h, open_v)


def open_map(height: int, width: int, *, obstacle_density: float, rng: np.random.Generator) -> np.ndarray:
    """Border walls and scattered rectangular obstacle blocks (sides of 1 to 3 cells).

    Blocks are dropped at uniform positions until at least ``obstacle_density``
    of the interior is wall; floor pockets cut off from the largest floor
    region are then filled, so the floor is connected (the final density can
    exceed the target by those pockets).

    Returns walls bool [height, width].
    """
    if height < BOX_SIZE + 2 or width < BOX_SIZE + 2:
        raise BoxPushError(f"open map must be at least 4x4 cells, got {height}x{width}")
    if not 0.0 <= obstacle_density < 1.0:
        raise BoxPushError(f"obstacle_density must be in [0, 1), got {obstacle_density}")
    ih, iw = height - 2, width - 2
    walls = np.ones((height, width), dtype=np.bool_)
    interior = np.zeros((ih, iw), dtype=np.bool_)
    target = int(np.ceil(obstacle_density * ih * iw))
    mean_area = ((1 + _MAX_OBSTACLE_SIDE) / 2) ** 2
    while (deficit := target - int(interior.sum())) > 0:
        # A batch sized for the deficit; overlaps leave a smaller deficit for the next round.
        n = max(1, int(np.ceil(deficit / mean_area)))
        sides = rng.integers(1, _MAX_OBSTACLE_SIDE + 1, size=(n, 2))
        r0 = rng.integers(0, ih, size=n)
        c0 = rng.integers(0, iw, size=n)
        r1 = np.minimum(r0 + sides[:, 0], ih)
        c1 = np.minimum(c0 + sides[:, 1], iw)
        interior |= _paint_rectangles(ih, iw, r0, c0, r1, c1)
    walls[1:-1, 1:-1] = interior
    labels, sizes = floor_components(walls)
    if len(sizes) == 0:
        raise BoxPushError(f"obstacle_density={obstacle_density} left no floor on a {height}x{width} map")
    return labels != int(np.argmax(sizes))


def place_goals(walls: np.ndarray, n_goals: int, rng: np.random.Generator) -> np.ndarray:
    """Goal cells onto which a box can be pushed, spread over the map.

    A cell qualifies when some box anchor covering it can be entered by a push
    from a neighbouring anchor (both anchors fit and the pusher cells behind
    are floor). The map is cut into about ``n_goals`` tiles and one random
    qualifying cell is drawn per tile (a random subset of tiles when more
    hold one), topped up with random cells when too few tiles do.

    walls: bool [H, W]. Returns int16 [n_goals, 2] distinct (row, col) cells.
    """
    walls = np.asarray(walls, dtype=np.bool_)
    if n_goals < 1:
        raise BoxPushError(f"n_goals must be at least 1, got {n_goals}")
    cells = np.argwhere(goal_candidates(walls))  # [K, 2], reading order
    if len(cells) < n_goals:
        raise BoxPushError(
            f"the map has only {len(cells)} cells onto which a box can be pushed, fewer than n_goals={n_goals}"
        )
    h, w = walls.shape
    ty = max(1, int(np.ceil(np.sqrt(n_goals * h / w))))
    tx = max(1, int(np.ceil(n_goals / ty)))
    tile = (cells[:, 0] * ty // h) * tx + cells[:, 1] * tx // w  # [K]
    key = rng.random(len(cells))
    order = np.lexsort((key, tile))  # by tile, then random within the tile
    first = order[np.r_[True, tile[order][1:] != tile[order][:-1]]]  # one random cell per non-empty tile
    if len(first) >= n_goals:
        chosen = rng.choice(first, size=n_goals, replace=False)
    else:
        rest = np.setdiff1d(np.arange(len(cells)), first)
        chosen = np.concatenate([first, rng.choice(rest, size=n_goals - len(first), replace=False)])
    return cells[np.sort(chosen)].astype(np.int16)


def goal_candidates(walls: np.ndarray) -> np.ndarray:
    """bool [H, W]: cells covered by an anchor that a box can be pushed into from a neighbour anchor."""
    walls = np.asarray(walls, dtype=np.bool_)
    floor = ~walls
    fits = anchor_fits(walls)
    enterable = np.zeros_like(fits)
    # A push in direction (dr, dc) enters anchor a from a - d, with pushers at a - 2d (and beside it).
    for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        before = _shifted(fits, -dr, -dc)
        if dr != 0:
            pusher_row = -3 * dr if dr < 0 else -2 * dr  # up: row r + 3; down: row r - 2
            pushers = _shifted(floor, pusher_row, 0) & _shifted(floor, pusher_row, 1)
        else:
            pusher_col = -3 * dc if dc < 0 else -2 * dc  # left: column c + 3; right: column c - 2
            pushers = _shifted(floor, 0, pusher_col) & _shifted(floor, 1, pusher_col)
        enterable |= fits & before & pushers
    return enterable | _shifted(enterable, 0, -1) | _shifted(enterable, -1, 0) | _shifted(enterable, -1, -1)


def floor_components(walls: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """4-connected components of the floor.

    Returns (labels int32 [H, W], -1 on walls and 0..K-1 on floor, numbered in
    reading order of their first cell; sizes int64 [K] cells per component).
    """
    labels = _label_floor(np.ascontiguousarray(walls, dtype=np.bool_))
    sizes = np.bincount(labels[labels >= 0], minlength=0).astype(np.int64)
    return labels, sizes


def _check_maze_args(height: int, width: int, corridor_width: int, wall_thickness: int, loop_fraction: float) -> None:
    if corridor_width < BOX_SIZE:
        raise BoxPushError(
            f"corridor_width must be at least {BOX_SIZE} (a box is {BOX_SIZE} cells wide), got {corridor_width}"
        )
    if wall_thickness < 1:
        raise BoxPushError(f"wall_thickness must be at least 1, got {wall_thickness}")
    if not 0.0 <= loop_fraction <= 1.0:
        raise BoxPushError(f"loop_fraction must be in [0, 1], got {loop_fraction}")
    need = corridor_width + 2 * wall_thickness
    if height < need or width < need:
        raise BoxPushError(
            f"a {height}x{width} maze cannot hold one room of corridor_width={corridor_width} "
            f"inside walls of thickness {wall_thickness} (needs at least {need}x{need})"
        )


@numba.njit(cache=True)
def _prim_tree(ny: int, nx: int, start: int, draws: np.ndarray, open_h: np.ndarray, open_v: np.ndarray) -> None:
    """Randomized Prim's algorithm over ny x nx rooms; opens the tree's walls in open_h / open_v.

    The frontier holds (room inside, room outside) pairs; each step pops a
    uniformly random one (index from the next pre-drawn uniform) and, if the
    outside room is still outside, opens the wall and adds that room's walls.
    """
    n = ny * nx
    inside = np.zeros(n, dtype=np.bool_)
    frontier_from = np.empty(4 * n + 4, dtype=np.int64)
    frontier_to = np.empty(4 * n + 4, dtype=np.int64)
    size = 0
    used = 0
    inside[start] = True
    room = start
    while True:
        i = room // nx
        j = room % nx
        for k in range(4):
            ni = i + (-1, 1, 0, 0)[k]
            nj = j + (0, 0, -1, 1)[k]
            if 0 <= ni < ny and 0 <= nj < nx and not inside[ni * nx + nj]:
                frontier_from[size] = room
                frontier_to[size] = ni * nx + nj
                size += 1
        room = -1
        while size > 0 and room < 0:
            pick = min(int(draws[used] * size), size - 1)
            used += 1
            a = frontier_from[pick]
            b = frontier_to[pick]
            size -= 1
            frontier_from[pick] = frontier_from[size]
            frontier_to[pick] = frontier_to[size]
            if inside[b]:
                continue
            inside[b] = True
            lo = min(a, b)
            hi = max(a, b)
            if hi - lo == 1 and lo // nx == hi // nx:
                open_h[lo // nx, lo % nx] = True
            else:
                open_v[lo // nx, lo % nx] = True
            room = b
        if room < 0:
            return


def _carve(
    height: int, width: int, corridor_width: int, wall_thickness: int, open_h: np.ndarray, open_v: np.ndarray
) -> np.ndarray:
    """Expand the room lattice to cells (rooms and opened walls become floor), centred in the map."""
    ny, nx = open_h.shape[0], open_v.shape[1]
    coarse = np.ones((2 * ny + 1, 2 * nx + 1), dtype=np.bool_)  # odd indices: rooms; even: walls and posts
    coarse[1::2, 1::2] = False
    coarse[1::2, 2:-1:2] = ~open_h
    coarse[2:-1:2, 1::2] = ~open_v
    row_sizes = np.where(np.arange(2 * ny + 1) % 2 == 1, corridor_width, wall_thickness)
    col_sizes = np.where(np.arange(2 * nx + 1) % 2 == 1, corridor_width, wall_thickness)
    fine = np.repeat(np.repeat(coarse, row_sizes, axis=0), col_sizes, axis=1)
    walls = np.ones((height, width), dtype=np.bool_)
    top = (height - fine.shape[0]) // 2
    left = (width - fine.shape[1]) // 2
    walls[top : top + fine.shape[0], left : left + fine.shape[1]] = fine
    return walls


def _paint_rectangles(
    h: int, w: int, r0: np.ndarray, c0: np.ndarray, r1: np.ndarray, c1: np.ndarray
) -> np.ndarray:
    """bool [h, w]: union of the half-open rectangles [r0, r1) x [c0, c1), by a 2-D difference array."""
    diff = np.zeros((h + 1, w + 1), dtype=np.int32)
    np.add.at(diff, (r0, c0), 1)
    np.add.at(diff, (r0, c1), -1)
    np.add.at(diff, (r1, c0), -1)
    np.add.at(diff, (r1, c1), 1)
    return diff.cumsum(axis=0).cumsum(axis=1)[:h, :w] > 0


def _shifted(arr: np.ndarray, dr: int, dc: int) -> np.ndarray:
    """out[r, c] = arr[r + dr, c + dc], False outside the array."""
    h, w = arr.shape
    out = np.zeros_like(arr)
    rs, re = max(0, -dr), min(h, h - dr)
    cs, ce = max(0, -dc), min(w, w - dc)
    if rs < re and cs < ce:
        out[rs:re, cs:ce] = arr[rs + dr : re + dr, cs + dc : ce + dc]
    return out


@numba.njit(cache=True)
def _label_floor(walls: np.ndarray) -> np.ndarray:
    h, w = walls.shape
    labels = np.full((h, w), -1, dtype=np.int32)
    queue = np.empty(h * w, dtype=np.int64)
    n_labels = 0
    for r in range(h):
        for c in range(w):
            if walls[r, c] or labels[r, c] >= 0:
                continue
            labels[r, c] = n_labels
            head = 0
            tail = 1
            queue[0] = r * w + c
            while head < tail:
                cell = queue[head]
                head += 1
                cr = cell // w
                cc = cell % w
                for k in range(4):
                    nr = cr + (-1, 1, 0, 0)[k]
                    nc = cc + (0, 0, -1, 1)[k]
                    if 0 <= nr < h and 0 <= nc < w and not walls[nr, nc] and labels[nr, nc] < 0:
                        labels[nr, nc] = n_labels
                        queue[tail] = nr * w + nc
                        tail += 1
            n_labels += 1
    return labels
