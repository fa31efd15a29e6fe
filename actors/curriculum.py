"""Exploration aids of the training harness: the config, and a start-state curriculum near the boxes.

In close cooperation a random team almost never lines two agents up behind a box (about one joint push
per 140k env steps on ``close-2b4a-30``), and the lone-push penalty then teaches the team to avoid boxes.
The curriculum is a reverse curriculum (Florensa et al. 2017, "Reverse Curriculum Generation"): at level R
a training episode starts with every box at most R + 1 pushes from a goal and two agents per box within
Manhattan radius r <= R of its push cells; R grows as the team succeeds, until the starts are the
scenario's own distribution. Level 0 is the fixed arena's task (one push, pushers in place), which the
team learns in seconds; each level then asks for a little more of the push sequence and of the approach.
Like the shaping (``actors.shaping``), it lives on the rollout side: every algorithm gets the same, and
evaluation never uses it.
"""

from __future__ import annotations

import math
from collections import deque
import numpy as np
from pydantic import Field

from env_server.core import BoxPushCore
from env_server.state import EnvState
from actors.shaping import push_cells
from actors.start_priorities import StartPriorities
from learner.config import ConfigModel


class ExplorationConfig(ConfigModel):
    """Training-side exploration aids (docs/LEARNING.md); the task's rules, rewards and evaluation stay the paper's."""

    SECTION = "explore"

    shaping_coef: float = Field(0.1, ge=0)
    """Weight of the potential-based shaping towards the push cells (0 = off; ``actors.shaping``)."""
    shaping_cap: int = Field(10, ge=1)
    """Walking distance beyond which the shaping no longer sees an agent (bounds its search)."""
    shaping_box_weight: float = Field(0.0, ge=0)
    """kappa: walking cells one push of a box towards its goal is worth in the shaping potential (0 = the
    potential sees only the agents' distance to the push cells, and a push that changes direction lowers it
    by the walk to the new push cells; ``actors.shaping``)."""
    curriculum: bool = True
    """Start training episodes near the boxes, widening the radius with the measured success."""
    start_radius: int = Field(0, ge=0)
    """First curriculum level R: each curriculum start draws a radius r uniformly in 0..R and puts each
    pushing agent within Manhattan distance r of its push cell."""
    move_boxes: bool = True
    """Curriculum starts also move each box to an anchor drawn uniformly among those at most R + 1 pushes
    from a goal (the reverse curriculum); False: boxes start where the scenario puts them and only the
    agents are placed near them."""
    radius_growth: int = Field(1, ge=1)
    """Radius added each time the curriculum episodes reach ``promote_success``."""
    radius_growth_factor: float = Field(1.0, ge=1)
    """Geometric growth on top: a promotion takes R to max(R + ``radius_growth``, ceil(R x factor)), capped at
    the full radius (1.0: additive only). On the 30x30 scenarios the full radius is 46, and one cell per promotion
    needs that many promotions; 1.25 reaches 46 from 4 in 10 promotions, and the early, short
    levels still grow one cell at a time."""
    promote_success: float = Field(0.6, gt=0, le=1)
    """Success rate over the last ``promote_window`` curriculum episodes that widens the radius."""
    promote_per_box: bool = True
    """The success a promotion measures: the share of the boxes delivered in the window's curriculum episodes
    (True), or the share of the episodes with every box delivered (False); the same with one box. With two
    boxes a team whose pairs each deliver 60% of the time wins 36% of its episodes, and an episode measure
    holds the curriculum until each pair is at 77% (``close-2b4a-14``: level 1 for hundreds of updates,
    docs/LEARNING.md)."""
    promote_window: int = Field(32, ge=1)
    """Curriculum episodes the success rate is measured over (the window restarts after each promotion).
    32: with the reverse curriculum the early levels are mastered within seconds, and a shorter window
    promotes sooner (measured: the whole curriculum done within 6-8 minutes on ``close-1b2a-10``, where 64
    had reached level 4-5 after 5 minutes)."""
    scenario_fraction: float = Field(0.2, ge=0, le=1)
    """Fraction of training episodes that start from the scenario's own distribution while the curriculum runs."""
    prioritise_starts: bool = False
    """Draw each curriculum box's anchor with weight ``priority_floor`` + (1 - s), s the moving average of
    whether boxes that started there were delivered (``actors.start_priorities``), instead of uniformly."""
    priority_rate: float = Field(0.1, gt=0, le=1)
    """Rate of the per-anchor moving average s (about the last 1 / rate boxes started at an anchor)."""
    priority_floor: float = Field(0.1, gt=0)
    """Weight an anchor keeps when every box from it is delivered (> 0: solved starts stay in the mix)."""
    hard_start_fraction: float = Field(0.0, ge=0, lt=1)
    """Once the curriculum has ended (its full radius reached), the share of training episodes that still start
    as full-radius curriculum starts whose box anchors are drawn by priority (``priority_floor`` + (1 - s), where
    the team fails most: Prioritized Level Replay after the curriculum); the priorities learn from every episode
    from the first update on. 0: every episode after the curriculum starts as the scenario's own. Independent
    of ``prioritise_starts`` (which draws by priority during the curriculum)."""
    curriculum_horizon: int = Field(0, ge=0)
    """Step limit of a curriculum start at level 0, growing by ``curriculum_horizon_growth`` per level and
    capped at the scenario's T (0: every episode gets T). A level-0 start is one joint push per box from done:
    with T = 100 a failing start holds its copy for 100 steps, a team of four sees about ten level-0 starts per
    1,024-step batch, and the push is learned ten times slower than in the 50-step two-agent room (measured,
    docs/LEARNING.md). The cut is a truncation: the learner bootstraps from the final state, and the limit is
    not in the observation (the episode's step counter starts at T minus the limit)."""
    curriculum_horizon_growth: int = Field(6, ge=0)
    """Steps the curriculum start's limit grows per level of radius (a level-R start needs up to R + 1 pushes
    and an approach of up to R cells)."""
    priority_fraction: float = Field(0.5, ge=0, lt=1)  # 1 would leave no start to promote on
    """Share of the curriculum starts whose boxes are drawn by priority; the others are drawn uniformly, and
    only they count towards a promotion, so that the radius grows with the typical start's success and is
    not held back by the starts the team fails most (which may need skills of a later level)."""


# The cells a box's next push needs, by push direction k: its footprint, the footprint moved one cell along
# the push (the cells it moves into) and moved one cell back (its push cells), as offsets from its anchor.
_FOOTPRINT = np.array([(0, 0), (0, 1), (1, 0), (1, 1)])
_PUSH_ZONE = np.stack([np.concatenate([_FOOTPRINT, _FOOTPRINT + d, _FOOTPRINT - d])
                       for d in np.array([(-1, 0), (1, 0), (0, -1), (0, 1)])])  # [4 directions, 12 cells, 2]


def push_zones(anchors: np.ndarray, best_dir: np.ndarray) -> np.ndarray:
    """int [K, 12, 2]: the cells (with repeats) of each anchor's (int [K, 2]) next push in its best direction:
    the box's footprint, the two cells it moves into and its two push cells (anchors with a valid push)."""
    return anchors[:, None, :] + _PUSH_ZONE[best_dir[anchors[:, 0], anchors[:, 1]]]


def place_boxes_near_goals(
    state: EnvState, walls: np.ndarray, potential: np.ndarray, best_dir: np.ndarray, max_pushes: int,
    rng: np.random.Generator, weights: np.ndarray | None = None,
) -> np.ndarray:
    """New box anchors int16 [M, 2]: each undelivered box at an anchor drawn among the free ones whose
    potential is in 1..``max_pushes`` and that have a valid best push, uniformly or in proportion to
    ``weights`` float [H, W] (positive); a box for which no such anchor is free keeps its anchor. The agents
    are placed afterwards (``place_near_boxes``), so they are ignored here; boxes never overlap each other.

    With several boxes, each box's next push (its push zone: footprint, the cells it moves into, its push
    cells; ``push_zones``) is kept clear of the zones of the boxes placed before it where any anchor allows:
    otherwise two boxes one push from one goal face each other, or a box's pushers stand in another's way, and
    the level-0 start (every pair in place, one push each) cannot be won by pushing at once (53% of them
    on ``close-2b4a-14``, measured: docs/LEARNING.md). Only where no such anchor is free does a box fall back
    to any free one."""
    candidate = (potential >= 1) & (potential <= max_pushes) & (best_dir >= 0)  # [H, W] anchors
    taken = walls.copy()
    reserved = np.zeros_like(walls)  # [H, W] the push zones of the boxes placed so far
    boxes = state.box_pos.copy()
    live = ~state.delivered
    for (r, c) in boxes[live]:
        taken[r : r + 2, c : c + 2] = True
    for b in np.flatnonzero(live):
        r, c = boxes[b]
        taken[r : r + 2, c : c + 2] = False  # the box's own cells are free for itself
        blocked = taken[:-1, :-1] | taken[1:, :-1] | taken[:-1, 1:] | taken[1:, 1:]  # [H-1, W-1]
        free = np.argwhere(candidate[:-1, :-1] & ~blocked)
        if len(free):
            zones = push_zones(free, best_dir)  # [F, 12, 2]: inside the map, every cell of a valid push being floor
            clear = ~reserved[zones[..., 0], zones[..., 1]].any(axis=1)
            if clear.any():
                free = free[clear]
            if weights is None:
                r, c = free[rng.integers(len(free))]
            else:
                p = weights[free[:, 0], free[:, 1]]
                r, c = free[rng.choice(len(free), p=p / p.sum())]
            boxes[b] = (r, c)
        taken[r : r + 2, c : c + 2] = True
        if best_dir[r, c] >= 0:
            zone = push_zones(np.array([(r, c)]), best_dir)[0]
            reserved[zone[:, 0], zone[:, 1]] = True
    return boxes.astype(np.int16)


def place_near_boxes(
    state: EnvState, walls: np.ndarray, best_dir: np.ndarray, radius: int, rng: np.random.Generator
) -> np.ndarray:
    """New agent cells int16 [N, 2]: two agents (in random order) per pushable box, each at a free floor cell
    within Manhattan distance ``radius`` of one of the box's two push cells; the other agents keep their cells
    (or move to a random free cell when a placed agent took theirs). Boxes are not moved."""
    h, w = walls.shape
    taken = walls.copy()
    for (r, c), gone in zip(state.box_pos, state.delivered, strict=True):
        if not gone:
            taken[r : r + 2, c : c + 2] = True
    agents = state.agent_pos.copy()
    order = rng.permutation(len(agents))
    placed = np.zeros(len(agents), bool)
    slot = 0
    for (r, c), gone in zip(state.box_pos, state.delivered, strict=True):
        k = int(best_dir[r, c])
        if gone or k < 0 or slot + 2 > len(agents):
            continue
        r1, c1, r2, c2 = push_cells(int(r), int(c), k)
        for pr, pc in ((r1, c1), (r2, c2)):
            rows, cols = np.mgrid[max(pr - radius, 0) : min(pr + radius, h - 1) + 1,
                                  max(pc - radius, 0) : min(pc + radius, w - 1) + 1]
            near = (np.abs(rows - pr) + np.abs(cols - pc) <= radius) & ~taken[rows, cols]
            if near.any():
                pick = rng.integers(int(near.sum()))
                cell = (rows[near][pick], cols[near][pick])
                agent = order[slot]
                agents[agent] = cell
                taken[cell] = True
                placed[agent] = True
            slot += 1
    for i in np.flatnonzero(~placed):
        r, c = agents[i]
        if taken[r, c]:
            free = np.argwhere(~taken)
            agents[i] = free[rng.integers(len(free))]
        taken[tuple(agents[i])] = True
    return agents.astype(np.int16)


def full_radius(walls: np.ndarray, potential: np.ndarray, best_dir: np.ndarray) -> int:
    """The smallest curriculum level R whose starts can be every start of the scenario: every pushable box
    anchor is within R + 1 pushes of a goal, and every free cell within Manhattan distance R of every push
    cell (walls bool [H, W], potential int [H, W], best_dir int [H, W], -1 where no push helps)."""
    anchors = np.argwhere((potential >= 1) & (best_dir >= 0))  # [A, 2]
    free = np.argwhere(~walls)  # [F, 2]
    if not len(anchors) or not len(free):
        return 0
    cells = np.array([push_cells(int(r), int(c), int(best_dir[r, c])) for r, c in anchors]).reshape(-1, 2)
    # max over free cells f of |p - f|_1 = max of the four corner projections (r + c, r - c, and their negatives)
    s, d = free.sum(1), free[:, 0] - free[:, 1]
    ps, pd = cells.sum(1), cells[:, 0] - cells[:, 1]
    walk = np.maximum.reduce([s.max() - ps, ps - s.min(), d.max() - pd, pd - d.min()]).max()
    return int(max(potential[anchors[:, 0], anchors[:, 1]].max() - 1, walk))


def next_radius(radius: int, growth: int, factor: float, full: int) -> int:
    """The level after a promotion from ``radius``: max(radius + growth, ceil(radius x factor)), at most
    ``full`` (the level whose starts are the scenario's own, where the curriculum ends)."""
    return min(max(radius + growth, math.ceil(radius * factor)), full)


class StartCurriculum:
    """The radius schedule and the re-placement of freshly reset copies (one per rollout worker)."""

    def __init__(self, config: ExplorationConfig, core: BoxPushCore, seed: int) -> None:
        self.config = config
        self.core = core
        # The curriculum ends at the first level whose starts can be any of the scenario's (14 on close-1b2a-10,
        # where height + width, the bound used before, kept it going for 6 more promotions that changed nothing).
        self.max_radius = full_radius(core.layout.walls, core.potential, core.best_push_dir)
        self.radius = min(config.start_radius, self.max_radius)  # a resumed run's may stand for "ended"
        self.rng = np.random.default_rng(seed)
        self.from_curriculum = np.zeros(core.n_envs, bool)  # [E] whether each copy's episode is a curriculum start
        self.prioritised = np.zeros(core.n_envs, bool)  # [E] whether its boxes were drawn by priority
        self._outcomes: deque[float] = deque(maxlen=config.promote_window)
        layout = core.layout
        self.priorities = (StartPriorities(layout.height, layout.width, config.priority_rate, config.priority_floor)
                           if config.prioritise_starts or config.hard_start_fraction > 0 else None)
        self.start_anchors = core.state().box_pos.copy()  # int16 [E, M, 2]: where each copy's boxes started
        self.start_step = np.zeros(core.n_envs, np.int32)  # [E] the step counter each copy's episode started at

    @property
    def needs_delivered(self) -> bool:
        """Whether :meth:`record` needs each box's delivered flag (the start priorities learn from it)."""
        return self.priorities is not None and (self.active or self.replaying)

    @property
    def active(self) -> bool:
        """Whether the radius still grows (the starts are not yet the scenario's own)."""
        # A map with fixed agent starts (ASCII arenas) has a one-point start distribution: nothing to widen.
        return self.config.curriculum and self.core.layout.agents is None and self.radius < self.max_radius

    @property
    def replaying(self) -> bool:
        """Whether the curriculum has ended and a share of the starts still go where the team fails."""
        return (self.config.curriculum and self.core.layout.agents is None and self.radius >= self.max_radius
                and self.config.hard_start_fraction > 0)

    def restart(self, env_ids: np.ndarray) -> None:
        """Re-place the agents of the copies ``env_ids``, just reset by the core, for curriculum starts."""
        self.from_curriculum[env_ids] = False
        self.prioritised[env_ids] = False
        self.start_step[env_ids] = 0
        if self.active:
            scenario_share, prioritised_share = self.config.scenario_fraction, (
                self.config.priority_fraction if self.config.prioritise_starts else 0.0)
        elif self.replaying:
            scenario_share, prioritised_share = 1.0 - self.config.hard_start_fraction, 1.0
        else:
            return
        for e in env_ids:
            if self.rng.random() < scenario_share:
                if self.priorities is not None:
                    self.start_anchors[e] = self.core.snapshot(int(e)).box_pos
                continue
            prioritised = (self.config.move_boxes and prioritised_share > 0
                           and (prioritised_share >= 1 or self.rng.random() < prioritised_share))
            self._curriculum_start(int(e), prioritised)

    def _curriculum_start(self, e: int, prioritised: bool) -> None:
        """Re-place copy ``e``'s boxes (by priority if ``prioritised``) and agents for a start at the radius."""
        walls, best_dir = self.core.layout.walls, self.core.best_push_dir
        state = self.core.snapshot(e)
        if self.config.move_boxes:
            weights = None
            if prioritised and self.priorities is not None:
                weights = self.priorities.weights()
                self.prioritised[e] = True
            boxes = place_boxes_near_goals(state, walls, self.core.potential, best_dir, self.radius + 1, self.rng,
                                           weights)
            state = EnvState(state.agent_pos, boxes, state.delivered, state.last_action, state.t)
        # A radius drawn up to the current one: the easy starts stay in the mix while harder ones come in.
        radius = int(self.rng.integers(0, self.radius + 1))
        agents = place_near_boxes(state, walls, best_dir, radius, self.rng)
        start = self.core.max_steps - self.horizon(self.radius)  # the core truncates at max_steps
        self.core.restore(e, EnvState(agents, state.box_pos, state.delivered, state.last_action, start))
        self.start_anchors[e] = state.box_pos
        self.start_step[e] = start
        self.from_curriculum[e] = True

    def horizon(self, level: int) -> int:
        """The step limit of a curriculum start at ``level`` (``curriculum_horizon``; the scenario's T when off)."""
        limit = self.core.max_steps
        if self.config.curriculum_horizon > 0:
            limit = min(limit, self.config.curriculum_horizon + self.config.curriculum_horizon_growth * level)
        return limit

    def record(self, env_ids: np.ndarray, success: np.ndarray, delivered: np.ndarray | None = None, *,
               reach: np.ndarray | None = None) -> None:
        """Outcomes of episodes that just ended in ``env_ids`` (success bool [K], each box's delivered flag
        bool [K, M] at the end, which the start priorities need, and the share of the boxes delivered float
        [K], which ``promote_per_box`` measures: None counts ``success``); widens the radius when the team
        succeeds."""
        if not (self.active or self.replaying):
            return
        if self.priorities is not None:
            if delivered is None:
                raise ValueError("prioritised starts need each box's delivered flag at the episode's end")
            self.priorities.record(self.start_anchors[env_ids].reshape(-1, 2), np.asarray(delivered).reshape(-1))
        if not self.active:
            return  # replaying: the radius is full, nothing to promote
        outcome = np.asarray(success, np.float64) if reach is None or not self.config.promote_per_box else reach
        for e, ok in zip(env_ids, outcome, strict=True):
            if self.from_curriculum[e] and not self.prioritised[e]:
                self._outcomes.append(float(ok))
        window = self.config.promote_window
        if len(self._outcomes) == window and sum(self._outcomes) >= self.config.promote_success * window:
            self.radius = next_radius(self.radius, self.config.radius_growth, self.config.radius_growth_factor,
                                      self.max_radius)
            self._outcomes.clear()
