"""Slow pure-Python reference of the world's rules, written straight from docs/ENVIRONMENT.md.

It shares no code with the numba kernels and resolves the rules differently
(sets and dicts instead of an occupancy grid, generic footprint differences
instead of hand-written entering cells, a fixpoint iteration instead of chain
walking, the literal "target of two or more agents" count over every moving
agent), so agreement on random states is strong evidence that both follow the
written rules. Positions are (row, col) tuples.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from dataclasses import dataclass

import numpy as np

from env_server.constants import ACTION_DELTAS, UNREACHABLE, WINDOW

Cell = tuple[int, int]


@dataclass(frozen=True)
class RefWorld:
    """The static map as the reference sees it."""

    walls: np.ndarray
    """bool [H, W]."""
    goal_mask: np.ndarray
    """bool [H, W]."""
    potential: np.ndarray
    """int32 [H, W] box potential (env_server.potential.box_potential of the map)."""
    close: bool
    """Close-cooperation mode (two pushers per box) when True."""


@dataclass(frozen=True)
class RefStep:
    """Outcome of one reference step."""

    agents: list[Cell]
    boxes: list[Cell]
    delivered: list[bool]
    reward: float


def footprint(anchor: Cell) -> set[Cell]:
    r, c = anchor
    return {(r, c), (r, c + 1), (r + 1, c), (r + 1, c + 1)}


def shifted(cell: Cell, action: int) -> Cell:
    dr, dc = ACTION_DELTAS[action]
    return cell[0] + dr, cell[1] + dc


def reference_step(
    world: RefWorld, agents: list[Cell], boxes: list[Cell], delivered: list[bool], actions: list[int]
) -> RefStep:
    """One step of the rules 1-7 from the start-of-step state."""
    agents = [(int(r), int(c)) for r, c in agents]
    boxes = [(int(r), int(c)) for r, c in boxes]
    delivered = [bool(d) for d in delivered]
    actions = [int(a) for a in actions]
    live = [b for b in range(len(boxes)) if not delivered[b]]
    box_at = {cell: b for b in live for cell in footprint(boxes[b])}
    agent_at = {p: i for i, p in enumerate(agents)}
    targets = [shifted(p, a) for p, a in zip(agents, actions)]

    # 1. push attempts: an agent whose move enters a box's footprint pushes it
    pushes: dict[tuple[int, int], list[int]] = defaultdict(list)
    for i, a in enumerate(actions):
        if a != 0 and targets[i] in box_at:
            pushes[(box_at[targets[i]], a)].append(i)
    reward = 0.0
    # 3. single push penalty
    if world.close:
        reward -= 0.5 * sum(1 for pushers in pushes.values() if len(pushers) == 1)
    # 2. box moves
    directions: dict[int, set[int]] = defaultdict(set)
    for b, a in pushes:
        directions[b].add(a)
    able: dict[int, tuple[int, set[Cell]]] = {}
    for b, dirs in directions.items():
        if len(dirs) != 1:
            continue
        (a,) = dirs
        if len(pushes[(b, a)]) < (2 if world.close else 1):
            continue
        entering = footprint(shifted(boxes[b], a)) - footprint(boxes[b])
        if all(not world.walls[cell] and cell not in box_at and cell not in agent_at for cell in entering):
            able[b] = (a, entering)
    claims = Counter(cell for _, entering in able.values() for cell in entering)
    moved = {b: a for b, (a, entering) in able.items() if all(claims[cell] == 1 for cell in entering)}
    cells_at_end: set[Cell] = set()
    for b, a in moved.items():
        cells_at_end |= footprint(shifted(boxes[b], a))

    # 4-5. agents
    moves: dict[int, bool] = {}
    for b, a in moved.items():
        for i in pushes[(b, a)]:
            moves[i] = True
    target_count = Counter(targets[i] for i, a in enumerate(actions) if a != 0)
    for i, a in enumerate(actions):
        if i in moves:
            continue
        t = targets[i]
        if a == 0 or world.walls[t] or t in box_at or t in cells_at_end or target_count[t] >= 2:
            moves[i] = False
        elif t in agent_at and targets[agent_at[t]] == agents[i]:
            moves[i] = False  # swap
    changed = True
    while changed:
        changed = False
        for i in range(len(agents)):
            if i in moves:
                continue
            t = targets[i]
            if t not in agent_at:
                moves[i] = True
                changed = True
            elif agent_at[t] in moves:
                moves[i] = moves[agent_at[t]]
                changed = True
    new_agents = [targets[i] if moves.get(i, False) else agents[i] for i in range(len(agents))]

    # 6-7. boxes, potential reward, delivery
    new_boxes = list(boxes)
    new_delivered = list(delivered)
    for b, a in moved.items():
        new_boxes[b] = shifted(boxes[b], a)
        before, after = world.potential[boxes[b]], world.potential[new_boxes[b]]
        if after < before:
            reward += 1.0
        elif after > before:
            reward -= 0.2
        if any(world.goal_mask[cell] for cell in footprint(new_boxes[b])):
            new_delivered[b] = True
            reward += 10.0
    return RefStep(new_agents, new_boxes, new_delivered, reward)


def reference_counterfactual(
    world: RefWorld, agents: list[Cell], boxes: list[Cell], delivered: list[bool], actions: list[int],
    deviation: dict[int, int],
) -> float:
    """Naive S_env distance: step the whole world under U and under U with ``deviation`` applied."""
    base = reference_step(world, agents, boxes, delivered, actions)
    changed_actions = list(actions)
    for i, u in deviation.items():
        changed_actions[i] = u
    alt = reference_step(world, agents, boxes, delivered, changed_actions)
    a = np.concatenate([np.array(base.boxes, dtype=float).reshape(-1), np.array(base.delivered, dtype=float)])
    b = np.concatenate([np.array(alt.boxes, dtype=float).reshape(-1), np.array(alt.delivered, dtype=float)])
    return float(np.linalg.norm(a - b))


def _push_valid(walls: np.ndarray, anchor: Cell, action: int) -> bool:
    """The box fits at anchor + d and both cells behind it (opposite to d) are floor."""
    h, w = walls.shape
    cells = footprint(shifted(anchor, action)) | (footprint(shifted(anchor, _opposite(action))) - footprint(anchor))
    return all(0 <= r < h and 0 <= c < w and not walls[r, c] for r, c in cells)


def _opposite(action: int) -> int:
    return {1: 2, 2: 1, 3: 4, 4: 3}[action]


def reference_observe(
    world: RefWorld, agents: list[Cell], boxes: list[Cell], delivered: list[bool], obs_boxes: int,
    far: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """(grid uint8 [N, 3 + 2x, 11, 11], box_mask bool [N, x]) of one copy, cell by cell; ``far``: boxes beyond
    the window fill the free slots, drawn clamped onto its edge (their best anchor: that, moved one push)."""
    h, w = world.walls.shape
    half = WINDOW // 2
    n = len(agents)
    grid = np.zeros((n, 3 + 2 * obs_boxes, WINDOW, WINDOW), dtype=np.uint8)
    mask = np.zeros((n, obs_boxes), dtype=bool)
    agent_cells = {tuple(map(int, p)): i for i, p in enumerate(agents)}
    for i, (ar, ac) in enumerate(agents):
        ar, ac = int(ar), int(ac)
        for y in range(WINDOW):
            for x in range(WINDOW):
                r, c = ar - half + y, ac - half + x
                inside = 0 <= r < h and 0 <= c < w
                grid[i, 0, y, x] = (not inside) or world.walls[r, c]
                grid[i, 1, y, x] = inside and agent_cells.get((r, c), i) != i
                grid[i, 2, y, x] = inside and world.goal_mask[r, c]
        ranked = []
        for b, anchor in enumerate(boxes):
            if delivered[b]:
                continue
            dist = min(max(abs(r - ar), abs(c - ac)) for r, c in footprint(tuple(map(int, anchor))))
            if dist <= half or far:
                ranked.append((dist, b))
        ranked.sort()
        for slot, (dist, b) in enumerate(ranked[:obs_boxes]):
            mask[i, slot] = True
            anchor = (int(boxes[b][0]), int(boxes[b][1]))
            p = world.potential[anchor]
            best, best_pot = None, p
            if 0 < p < UNREACHABLE:
                for a in (1, 2, 3, 4):
                    nxt = shifted(anchor, a)
                    if _push_valid(world.walls, anchor, a) and world.potential[nxt] < best_pot:
                        best, best_pot = nxt, world.potential[nxt]
            if dist > half:  # beyond the window: the footprint put on the window's edge, in map cells
                anchor_seen = (ar - half + min(max(anchor[0] - ar + half, 0), WINDOW - 2),
                               ac - half + min(max(anchor[1] - ac + half, 0), WINDOW - 2))
                if best is not None:
                    best = (anchor_seen[0] + best[0] - anchor[0], anchor_seen[1] + best[1] - anchor[1])
                anchor = anchor_seen
            _draw(grid[i, 3 + 2 * slot], footprint(anchor), ar, ac)
            if best is not None:
                _draw(grid[i, 4 + 2 * slot], footprint(best), ar, ac)
    return grid, mask


def _draw(channel: np.ndarray, cells: set[Cell], ar: int, ac: int) -> None:
    half = WINDOW // 2
    for r, c in cells:
        y, x = r - ar + half, c - ac + half
        if 0 <= y < WINDOW and 0 <= x < WINDOW:
            channel[y, x] = 1
