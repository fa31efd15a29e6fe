"""Random worlds for the core's tests: maps with goals, valid states around the boxes, actions that push a lot.

Shared by tests/env_server/test_core.py and test_effects.py (a module of its own, imported by package path).
"""

from __future__ import annotations

import numpy as np

from env_server.constants import ACTION_DELTAS, NUM_ACTIONS
from env_server.core import EnvState
from env_server.layout import Layout
from env_server.potential import anchor_fits, box_potential


DELTAS = np.array(ACTION_DELTAS)  # [5, 2]


def random_walls(rng: np.random.Generator, h: int, w: int, density: float) -> np.ndarray:
    """Border walls plus random interior wall cells (bool [H, W])."""
    walls = rng.random((h, w)) < density
    walls[0, :] = walls[-1, :] = walls[:, 0] = walls[:, -1] = True
    return walls


def random_world(
    rng: np.random.Generator, h: int, w: int, n_agents: int, n_boxes: int, density: float = 0.1
) -> tuple[Layout, EnvState]:
    """A random map with goals and a random valid state: boxes anywhere they fit off the goals
    (reachable or not: the rules do not care; a third of them one or two pushes from a goal),
    agents packed around the boxes, some boxes delivered."""
    while True:
        walls = random_walls(rng, h, w, density)
        floor = np.argwhere(~walls)
        goals = floor[rng.choice(len(floor), size=min(2, len(floor)), replace=False)]
        goal_mask = np.zeros_like(walls)
        goal_mask[goals[:, 0], goals[:, 1]] = True
        potential = box_potential(walls, goal_mask)
        fits = anchor_fits(walls) & (potential != 0)
        near_goal = np.argwhere(fits & (potential <= 2))  # one or two pushes from a goal: deliveries happen
        anywhere = np.argwhere(fits & (potential > 2))
        anchors = np.concatenate([near_goal[rng.permutation(len(near_goal))][: max(1, n_boxes // 3)],
                                  anywhere[rng.permutation(len(anywhere))], near_goal])
        taken = walls.copy()
        boxes = []
        for r, c in anchors:
            if len(boxes) == n_boxes:
                break
            if not taken[r : r + 2, c : c + 2].any():
                taken[r : r + 2, c : c + 2] = True
                boxes.append((r, c))
        if len(boxes) < n_boxes:
            continue
        # agents: a pusher pair on a random side of most boxes, then cells next to boxes
        # (where pushes and conflicts happen), then anywhere
        pairs = []
        for r, c in boxes:
            side = rng.integers(4)
            pair = [((r - 1, c), (r - 1, c + 1)), ((r + 2, c), (r + 2, c + 1)),
                    ((r, c - 1), (r + 1, c - 1)), ((r, c + 2), (r + 1, c + 2))][side]
            if rng.random() < 0.7 and all(not taken[p] for p in pair) and len(pairs) + 2 <= n_agents:
                for p in pair:
                    taken[p] = True
                pairs.extend(pair)
        near = np.zeros_like(walls)
        for r, c in boxes:
            near[max(r - 1, 0) : r + 3, max(c - 1, 0) : c + 3] = True
        free_near = np.argwhere(near & ~taken)
        free_far = np.argwhere(~near & ~taken)
        free_near = free_near[rng.permutation(len(free_near))][: (n_agents - len(pairs)) // 2]
        cells = np.concatenate([np.array(pairs, dtype=np.int64).reshape(-1, 2), free_near,
                                free_far[rng.permutation(len(free_far))]])
        if len(cells) < n_agents:
            continue
        agents = cells[:n_agents]
        agents = agents[rng.permutation(n_agents)]
        layout = Layout(walls=walls, goals=goals, n_agents=n_agents, n_boxes=n_boxes,
                        agents=agents, boxes=np.array(boxes))
        delivered = rng.random(n_boxes) < 0.15
        delivered[rng.integers(n_boxes)] = False
        state = EnvState(agent_pos=layout.agents.copy(), box_pos=layout.boxes.copy(), delivered=delivered,
                         last_action=np.zeros(n_agents, dtype=np.int8), t=0)
        return layout, state


def push_biased_actions(rng: np.random.Generator, walls: np.ndarray, agent_pos: np.ndarray, box_pos: np.ndarray,
                        delivered: np.ndarray, p_push: float = 0.6) -> np.ndarray:
    """int64 [E, N] actions that make many pushes, pair pushes and push conflicts.

    Every box gets a favoured direction (the side with most neighbours, ties
    at random); an agent next to a box pushes it with probability p_push when
    its push goes that way and 0.15 otherwise; agents that do not push act
    uniformly. agent_pos [E, N, 2], box_pos [E, M, 2], delivered [E, M]."""
    e, n = agent_pos.shape[:2]
    box_id = np.full((e, *walls.shape), -1, dtype=np.int64)
    ee, bb = np.nonzero(~delivered)
    for dr in (0, 1):
        for dc in (0, 1):
            box_id[ee, box_pos[ee, bb, 0] + dr, box_pos[ee, bb, 1] + dc] = bb
    ev = np.arange(e)[:, None]
    pushed = np.stack([box_id[ev, agent_pos[..., 0] + DELTAS[a, 0], agent_pos[..., 1] + DELTAS[a, 1]]
                       for a in range(1, NUM_ACTIONS)], axis=-1)  # [E, N, 4] box each move would push
    # favoured direction of a box: where most of its neighbours could push it (pairs first), ties at random
    pushers = np.zeros((e, box_pos.shape[1], 4))
    ei, ni, ki = np.nonzero(pushed >= 0)
    np.add.at(pushers, (ei, pushed[ei, ni, ki], ki), 1.0)
    favoured = np.argmax(pushers + rng.random(pushers.shape), axis=-1) + 1  # [E, M]
    acts = rng.integers(0, NUM_ACTIONS, size=(e, n))
    keys = rng.random((e, n, 4))
    for a in rng.permutation(np.arange(1, NUM_ACTIONS)):
        b = pushed[..., a - 1]
        chance = np.where(favoured[ev, np.maximum(b, 0)] == a, p_push, 0.15)
        acts = np.where((b >= 0) & (keys[..., a - 1] < chance), a, acts)
    return acts


def neighbour_pairs(agent_pos: np.ndarray, rng: np.random.Generator, count: int) -> np.ndarray:
    d = np.abs(agent_pos[:, None, :].astype(int) - agent_pos[None, :, :]).max(-1)
    i, j = np.nonzero((d <= 3) & (d > 0))
    pick = rng.permutation(len(i))[:count]
    return np.stack([i[pick], j[pick]], axis=1)
