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


def move_targets(positions: torch.Tensor) -> torch.Tensor:
    """int [..., A, 2]: the cell each action a of an agent at ``positions`` int [..., 2] walks into (stay: its own)."""
    deltas = torch.tensor(ACTION_DELTAS, dtype=positions.dtype, device=positions.device)  # [A, 2]
    return positions[..., None, :] + deltas


def collision_free(positions: torch.Tensor, actions: torch.Tensor, mask: torch.Tensor,
                   at: int | None = None) -> torch.Tensor:
    """bool [G, K, A] (with ``at`` = m: [G, A], position m only): whether action a of group position m avoids
    the moves of the group's earlier deciders.

    positions int [G, K, 2] (each member's cell), actions [G, K] (the earlier positions' actions count; a
    teacher-forced pass gives the taken ones, the decoder its choices so far), mask bool [G, K]. Position m may
    not move into the cell an earlier member j < m moves into (the world stops both: ENVIRONMENT.md, rule 5),
    nor into j's cell while j moves into m's (a swap, which also stops both); stay is always allowed. Why: a
    greedy memoryless pair that targets one cell from two sides repeats the same blocked step for the rest of
    the episode (measured: 30 of 32 failed greedy episodes of a 89.8% room policy; docs/LEARNING.md), and the
    sequential decoder knows its predecessors' choices, so it can rule the collision out. The decoder asks for
    one position per step (``at``): O(G K A) work rather than the whole table's O(G K^2 A)."""
    targets = move_targets(positions)  # [G, K, A, 2]
    chosen = targets.gather(2, actions.long().clamp(min=0)[..., None, None].expand(-1, -1, 1, 2))[:, :, 0]  # [G, K, 2]
    moving = (actions != 0) & mask  # [G, K]: j leaves its cell
    k = positions.shape[1]
    earlier = torch.ones(k, k, dtype=torch.bool, device=positions.device).tril(-1)  # [m, j]: j < m
    rows = slice(None) if at is None else slice(at, at + 1)  # the deciders m asked about
    own, own_targets, earlier = positions[:, rows], targets[:, rows], earlier[rows]  # [G, M, 2], [G, M, A, 2], [M, K]
    # same[g, m, j, a]: m's action a enters the cell j moves into; swap: it enters j's cell while j enters m's.
    same = (own_targets[:, :, None] == chosen[:, None, :, None]).all(-1)  # [G, M, K(j), A]
    into_j = (own_targets[:, :, None] == positions[:, None, :, None]).all(-1)  # [G, M, K, A]
    j_into_m = (chosen[:, None, :] == own[:, :, None]).all(-1)  # [G, M, K(j)]
    blocked = (same | (into_j & j_into_m[..., None])) & (earlier[None] & moving[:, None, :])[..., None]
    allowed = ~blocked.any(2)  # [G, M, A]
    allowed[..., 0] = True
    return allowed if at is None else allowed[:, 0]


def mask_logits(logits: torch.Tensor, allowed: torch.Tensor | None) -> torch.Tensor:
    """logits [..., A] with the disallowed actions pushed to a large negative value (None: unchanged).

    A finite value, not -inf: softmax gives them probability 0 and log-softmax stays finite, so the entropy
    term p log p is 0 for them rather than NaN.
    """
    if allowed is None:
        return logits
    return logits.masked_fill(~allowed, torch.finfo(logits.dtype).min / 4)
