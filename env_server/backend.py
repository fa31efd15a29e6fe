"""``EnvBackend``: the one interface of a world of E copies, whether it steps here or behind the wire.

The in-process core (``env_server.core.BoxPushCore``) and the environment service's client
(``env_server.client.EnvClient``) both satisfy it, so that what sits on a world (the PettingZoo env,
the rollout workers, the benchmarks) takes either without knowing which, as PufferLib puts its backends
behind one interface. It is structural (a ``typing.Protocol``): neither class derives from it, and the
PettingZoo env types its core with it instead of importing the client (which pulls in gRPC and imports
the PettingZoo env back). ``tests/env_server/test_backend.py`` checks that both classes have every member.

The counterfactual queries (``counterfactual``, ``counterfactual_pairs``, ``counterfactual_sweep``) are the
core's alone: the probe runs them in process, never over the wire.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np

from env_server.layout import Layout
from env_server.state import BranchResult, EnvState, GlobalState, Observation, StepResult


class EnvBackend(Protocol):
    """E copies of one layout stepped together (shapes: docs/INTERFACES.md, "Core")."""

    @property
    def layout(self) -> Layout:
        """The static map every copy plays on."""

    @property
    def n_envs(self) -> int:
        """E, the copies."""

    @property
    def n_agents(self) -> int:
        """N, the agents of each copy."""

    @property
    def n_boxes(self) -> int:
        """M, the boxes of each copy."""

    @property
    def obs_boxes(self) -> int:
        """x, the box slots of an observation."""

    @property
    def far_boxes(self) -> bool:
        """Whether free box slots show the nearest boxes beyond the window, clamped onto its edge."""

    @property
    def n_channels(self) -> int:
        """C = 3 + 2x, the channels of an observation window."""

    @property
    def max_steps(self) -> int:
        """T, the step limit of an episode."""

    @property
    def auto_reset(self) -> bool:
        """Whether a copy whose episode ended starts the next one within the step."""

    @property
    def potential(self) -> np.ndarray:
        """int32 [H, W] box potential (read-only)."""

    @property
    def best_push_dir(self) -> np.ndarray:
        """int8 [H, W] direction of each anchor's best push, -1 where none (read-only)."""

    @property
    def steps(self) -> np.ndarray:
        """int32 [E] steps of each copy's current episode."""

    def reset(self, seed: int | None = None, env_ids: Sequence[int] | np.ndarray | None = None) -> None:
        """Start new episodes in the copies ``env_ids`` (all by default)."""

    def step(self, actions: np.ndarray) -> StepResult:
        """Step every copy under actions int [E, N] in 0..4."""

    def observe(self, out: Observation | None = None) -> Observation:
        """The observation of the current state (into ``out`` when given)."""

    def state(self) -> GlobalState:
        """The global state of every copy."""

    def snapshot(self, e: int) -> EnvState:
        """The state of copy ``e``."""

    def restore(self, e: int, state: EnvState) -> None:
        """Put copy ``e`` in ``state``."""

    def branch(self, state: EnvState, joint_actions: np.ndarray) -> BranchResult:
        """The next states of ``state`` under each joint action of int [B, N], the live copies untouched."""

    def close(self) -> None:
        """Release what the world holds (a remote environment and its channel; nothing for the core)."""
