"""Probe workers: counterfactual labels for sampled windows (DESIGN.md 3.3, docs/PROBE.md).

``ProbeWorker`` is a plain class (testable in-process): it holds its own
``BoxPushCore`` for the rollout's layout, and turns a ``ProbeRequest`` (W
consecutive states of one env copy and the actions taken) into a
``LabelBatch``:

1. per window step, the instantaneous labels (``step_labels``): from one
   ``core.counterfactual_sweep`` (one run of the box rules, the world's one
   counterfactual kernel), delta and the effect sets of the single deviations
   for every agent, and those of the 25 joint deviations for candidate pairs
   at a common box; with ``probe.reach_horizon`` > 0 also the reach labels of
   ``actors.reach_labels`` (pairs that could push a box together soon);
2. the carry-back along the window (``actors.labels.window_labels``);
3. the choice of agent and pair samples (``actors.labels.select_samples``,
   drawn with a generator seeded by the worker seed and the request key, so a
   request gets the same samples whichever worker computes it);
4. the selected agents' observations at every window step, rendered with
   ``core.restore`` + ``core.observe``.

``probe_actor_class`` wraps the class as a Ray actor class; ``ray.remote`` is
applied there, not at import, so importing this module starts nothing.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from actors.labels import (
    StepLabels,
    adjacent_boxes,
    affect_from_deltas,
    at_common_box,
    effect_union,
    jaccard,
    joint_coupling,
    select_samples,
    window_labels,
)
from actors.probe_types import ProbeConfig, ProbeRequest
from actors.reach_labels import reach_labels
from env_server.constants import WINDOW, Mode
from env_server.core import BoxPushCore
from env_server.layout import Layout
from env_server.scenarios import Scenario, build_layout, get_scenario
from env_server.state import EnvState
from learner.config import ConfigError
from learner.grouping import neighbour_pairs
from learner.label_batch import LabelBatch

__all__ = ["LabelBatch", "ProbeConfig", "ProbeRequest", "ProbeWorker", "probe_actor_class"]


class ProbeWorker:
    """Labels ProbeRequests of one layout (module docstring). Not thread-safe (one core)."""

    def __init__(
        self,
        world: Layout | Scenario | str,
        config: ProbeConfig | None = None,
        *,
        mode: Mode | str | None = None,
        layout_seed: int = 0,
        obs_boxes: int = 3,
        seed: int = 0,
        far_boxes: bool = False,
    ) -> None:
        """world: a Layout (then ``mode`` is required), a Scenario or a registered scenario name (its
        layout built with ``layout_seed``, the rollout's map seed; ``mode`` defaults to the scenario's)."""
        if isinstance(world, str):
            world = get_scenario(world)
        if isinstance(world, Scenario):
            layout = build_layout(world, layout_seed)
            mode = world.mode if mode is None else mode
        elif isinstance(world, Layout):
            if mode is None:
                raise ConfigError("ProbeWorker built from a Layout needs mode= (close or normal)")
            layout = world
        else:
            raise ConfigError(f"ProbeWorker needs a Layout, a Scenario or a scenario name, got {type(world).__name__}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ConfigError(f"seed must be a non-negative integer, got {seed!r}")
        self.config = config or ProbeConfig()
        self.layout = layout
        self.seed = int(seed)
        self._core = BoxPushCore(layout, n_envs=1, mode=mode, obs_boxes=obs_boxes, seed=self.seed, far_boxes=far_boxes)

    @property
    def mode(self) -> Mode:
        return self._core.mode

    def ready(self) -> bool:
        """True once built (lets a caller wait for a remote actor's construction)."""
        return True

    def step_labels(self, state: EnvState, joint_action: np.ndarray) -> StepLabels:
        """Instantaneous affect and related labels of one state under the joint action int [N]."""
        cfg = self.config
        pairs = neighbour_pairs(np.asarray(state.agent_pos)[None], cfg.neighbour_distance)  # [P, 2], E = 1
        adjacent = adjacent_boxes(state.agent_pos, state.box_pos, state.delivered, self.layout.walls.shape)
        common = np.flatnonzero(at_common_box(adjacent, pairs))  # [Pc]
        sweep = self._core.counterfactual_sweep(state, joint_action, pairs[common])
        affect = affect_from_deltas(sweep.delta, cfg.affect_threshold)  # delta [N, 5] -> [N]
        single, joint = sweep.single, sweep.joint  # [N, 5, K], [Pc, 5, 5, K]
        sets = effect_union(single)  # [N, L]
        related = jaccard(sets[pairs[:, 0]], sets[pairs[:, 1]])  # [P]
        if common.size:
            coupled = joint_coupling(joint, single[pairs[common, 0]], single[pairs[common, 1]])
            related[common] = np.maximum(related[common], coupled.astype(np.float32))
        if cfg.reach_horizon:
            reach = reach_labels(
                self.layout.walls, self._core.potential, state.agent_pos, state.box_pos, state.delivered,
                pairs, cfg.reach_horizon, cfg.gamma_label,
            )
            related = np.maximum(related, reach)
        return StepLabels(affect=affect, pairs=pairs, related=related)

    def compute(self, request: ProbeRequest) -> LabelBatch:
        """The labelled samples of one request."""
        start = time.perf_counter()
        if not isinstance(request, ProbeRequest):
            raise ConfigError(f"compute needs a ProbeRequest, got {type(request).__name__}")
        if (request.n_agents, request.n_boxes) != (self.layout.n_agents, self.layout.n_boxes):
            raise ConfigError(
                f"request has {request.n_agents} agents and {request.n_boxes} boxes; this probe's layout has "
                f"{self.layout.n_agents} and {self.layout.n_boxes}"
            )
        if request.window > self.config.window:
            raise ConfigError(f"request window {request.window} exceeds the configured window {self.config.window}")
        cfg = self.config
        w = request.window
        steps = [self.step_labels(request.state(k), request.joint_actions[k]) for k in range(w)]
        labels = window_labels(steps, cfg.gamma_label)
        rng = np.random.default_rng([self.seed, *request.key])
        agents, rows, local = select_samples(labels, cfg.max_agents_per_request, cfg.min_negative_pairs, rng)
        s, x = agents.shape[0], self._core.obs_boxes
        obs = np.empty((s, w, self._core.n_channels, WINDOW, WINDOW), dtype=np.uint8)  # [S, W, C, 11, 11]
        box_mask = np.empty((s, w, x), dtype=np.bool_)  # [S, W, x]
        for k in range(w):
            self._core.restore(0, request.state(k))
            seen = self._core.observe()
            obs[:, k] = seen.grid[0, agents]
            box_mask[:, k] = seen.box_mask[0, agents]
        return LabelBatch(
            key=request.key,
            agent_id=agents,
            obs=obs,
            box_mask=box_mask,
            pos=np.ascontiguousarray(request.agent_pos[:, agents].transpose(1, 0, 2)),
            hidden0=np.ascontiguousarray(request.hidden0[agents]),
            sigma=np.ascontiguousarray(labels.sigma[:, agents].T),
            pair=local,
            w=labels.w[rows],
            w_valid=labels.w_valid[rows],
            created_at=request.created_at,
            labels_computed=int(w * request.n_agents + sum(st.pairs.shape[0] for st in steps)),
            compute_seconds=time.perf_counter() - start,
        )


def probe_actor_class(num_cpus: float = 1.0, max_restarts: int = 0, resources: dict[str, float] | None = None) -> Any:
    """``ProbeWorker`` as a Ray actor class with these options (``ProbePool`` restarts dead actors itself,
    hence no automatic restarts by default; ``resources``: custom resources, ``PlacementConfig.request``). Build
    actors with ``cls.remote(world, config, seed=...)``."""
    import ray  # imported here: the plain worker must not need Ray

    return ray.remote(num_cpus=num_cpus, max_restarts=max_restarts, resources=resources or {})(ProbeWorker)
