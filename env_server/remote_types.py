"""Records of the environment service that the in-process core has no use for: what to build, what was built.

Plain numpy dataclasses (no gRPC): ``env_server.wire`` turns them into
messages and back, the server (``env_server.grpc_server``) and the client
(``env_server.client``) hand them around.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from env_server.layout import Layout
from env_server.state import EnvState, GlobalState, Observation

DEFAULT_OBS_BOXES = 3
"""x of an environment whose spec leaves ``obs_boxes`` at 0 (the paper's default)."""


@dataclass(frozen=True)
class EnvSpec:
    """What ``Create`` builds: a scenario (registry name or ASCII map text) and its settings."""

    scenario: str = ""
    """Registry name (``sosmarl scenarios``); empty when ``ascii_map`` is given."""
    ascii_map: str = ""
    """Text of an ASCII map (``#`` ``.`` ``A`` ``B`` ``G``); never a path: a server reads no files for a client."""
    mode: str = ""
    """"close" or "normal"; empty keeps the scenario's mode (close for ASCII maps)."""
    max_steps: int = 0
    """Step limit T; 0 keeps the scenario's."""
    seed: int = 0
    """Seed of the copies' episodes."""
    n_envs: int = 1
    """E: copies stepped together by every call."""
    map_seed: int = 0
    """Seed of a generated scenario's walls and goals (ignored by ASCII maps)."""
    obs_boxes: int = DEFAULT_OBS_BOXES
    """x: boxes each agent observes."""
    auto_reset: bool = False
    """Copies that finish an episode start the next one right after the step."""
    overrides: tuple[str, ...] = ()
    """Further scenario fields as ``key=value`` strings (``n_agents=6``), as ``--set`` takes them."""
    far_boxes: bool = False
    """Free box slots show the nearest boxes beyond the window, clamped onto its edge (``model.far_boxes``)."""


@dataclass(frozen=True)
class EnvInfo:
    """The static description of a hosted environment: what a client needs to behave like the core."""

    env_id: str
    """Id of the environment on its server."""
    scenario: str
    """The resolved scenario's name (overrides appended)."""
    mode: str
    """"close" or "normal"."""
    max_steps: int
    """Step limit T."""
    n_envs: int
    """E copies."""
    obs_boxes: int
    """x box slots per observation."""
    auto_reset: bool
    """Whether finished copies restart by themselves."""
    layout: Layout
    """Walls, goals and fixed starts (N and M come with it)."""
    potential: np.ndarray
    """int32 [H, W] box potential of every anchor."""
    best_push_dir: np.ndarray
    """int8 [H, W] direction of each anchor's best push, -1 where none."""
    far_boxes: bool = False
    """Whether free box slots show the boxes beyond the window (``BoxPushCore.far_boxes``)."""


@dataclass(frozen=True)
class EnvView:
    """The current state of an environment's copies, as Reset, Observe and (optionally) Step return it."""

    observation: Observation
    """Every agent's window, [E, N, ...]."""
    state: GlobalState
    """The global state, [E, ...]."""
    steps: np.ndarray
    """int32 [E] steps of each copy's current episode."""


@dataclass(frozen=True)
class ResetCall:
    """Arguments of ``Reset``."""

    env_id: str
    """Environment to reset."""
    seed: int | None = None
    """Re-seed every copy first (only with all copies)."""
    env_ids: np.ndarray | None = None
    """int64 [K] copies to reset; None = all."""


@dataclass(frozen=True)
class StepCall:
    """Arguments of ``Step``."""

    env_id: str
    """Environment to step."""
    actions: np.ndarray
    """int [E, N] joint actions in 0..4 (int8 on the wire)."""
    observe: bool = True
    """Also return the observation and state after the step."""


@dataclass(frozen=True)
class CopyCall:
    """Arguments of ``Snapshot`` and (with ``state``) ``Restore``."""

    env_id: str
    """Environment."""
    copy: int
    """Copy index in 0..E-1."""
    state: EnvState | None = None
    """The state to restore (Restore only)."""


@dataclass(frozen=True)
class BranchCall:
    """Arguments of ``Branch``."""

    env_id: str
    """Environment whose map and rules step the branches."""
    state: EnvState
    """The state every branch starts from."""
    joint_actions: np.ndarray
    """int [B, N] one joint action per branch."""
