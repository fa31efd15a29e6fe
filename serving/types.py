"""Records of the policy service (no torch, no gRPC): one request, one decision, the loaded policy's description.

``serving.wire`` maps them to messages; ``serving.holder`` computes them with ``Policy.act``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from learner.grouping import GroupAssignment


@dataclass(frozen=True)
class ActInput:
    """Observations of E copies x N agents to decide for."""

    grid: np.ndarray
    """uint8 [E, N, C, 11, 11] observation windows."""
    box_mask: np.ndarray
    """bool [E, N, x]."""
    agent_pos: np.ndarray
    """int [E, N, 2] agent cells (grouping reads distances from them)."""
    hidden: np.ndarray | None = None
    """float32 [E, N, H] affect-GRU state from the previous decision; None at an episode start (zeros)."""
    greedy: bool = False
    """Most probable actions instead of samples."""


@dataclass(frozen=True)
class ActOutput:
    """One joint decision and the policy version that made it."""

    actions: np.ndarray
    """int64 [E, N]."""
    groups: GroupAssignment
    """Groups, decision order and sigma of this step."""
    hidden: np.ndarray
    """float32 [E, N, H] to pass with the next request of these copies."""
    policy_version: int
    """Version (learner update counter) of the weights used."""


@dataclass(frozen=True)
class PolicyInfo:
    """What ``GetConfig`` reports about the loaded policy."""

    policy_version: int
    """Version of the weights now served."""
    model_config_json: str
    """``learner.config.ModelConfig`` as JSON."""
    grouping_config_json: str
    """``learner.config.GroupingConfig`` as JSON."""
    source: str
    """The file the weights came from."""
    obs_boxes: int
    """x of the observations the policy takes."""
    channels: int
    """C = 3 + 2x."""
    hidden_size: int
    """H of the affect-GRU state."""
