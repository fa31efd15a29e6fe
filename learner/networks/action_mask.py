"""Available actions: a move into a wall is masked out of the policy (SMAC's and MAPPO's "available actions").

A move into a wall is a no-op (the agent stays), so masking it never removes a distinct outcome; it removes
the one that makes a deterministic, memoryless policy loop forever against a wall (docs/LEARNING.md), and it
lets the critic's max over actions ignore Q-values of actions that are never taken, hence never trained.
Moves into boxes (push attempts) and into other agents stay available: whether they succeed depends on the
others. The mask is read off the agent's own observation, so acting and learning compute the same one.
"""

from __future__ import annotations

import torch

from env_server.constants import ACTION_DELTAS, WINDOW

_CENTRE = WINDOW // 2
WALL_CHANNEL = 0
"""Channel of the observation grid that holds walls (cells outside the map read as wall)."""


def wall_moves_allowed(grid: torch.Tensor) -> torch.Tensor:
    """bool [B, A]: True where action a does not walk into a wall; grid uint8 [B, C, 11, 11]. Stay is always allowed."""
    walls = grid[:, WALL_CHANNEL]  # [B, 11, 11]
    columns = [walls[:, _CENTRE + dr, _CENTRE + dc] == 0 for dr, dc in ACTION_DELTAS]
    return torch.stack(columns, dim=-1)  # stay (0, 0) is the agent's own cell, never a wall


def mask_logits(logits: torch.Tensor, allowed: torch.Tensor | None) -> torch.Tensor:
    """logits [..., A] with the disallowed actions pushed to a large negative value (None: unchanged).

    A finite value, not -inf: softmax gives them probability 0 and log-softmax stays finite, so the entropy
    term p log p is 0 for them rather than NaN.
    """
    if allowed is None:
        return logits
    return logits.masked_fill(~allowed, torch.finfo(logits.dtype).min / 4)
