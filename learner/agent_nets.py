"""Per-agent views of the SOS-MARL networks for the baselines (every agent its own group, grouping ``none``).

The baselines reuse the Policy's observation encoder (CNN + GAT) and its group encoder over a group of
one (a transformer block over one token: a residual MLP), so that SOS-MARL and its baselines see the
same features. With one agent per group the sequential actor has only its start token to condition
on: it is a per-agent policy pi(a_i | o_i) (MAPPO's shared actor), and the group critic at position 1
is a per-agent Q(o_i, .) (QMIX's agent network). Flat agent layout throughout: B = rows * N.
"""

from __future__ import annotations

from typing import Protocol

import torch

from learner.networks.actor import SequentialActor
from learner.networks.critic import GroupCritic
from learner.networks.group_encoder import GroupEncoder
from learner.networks.obs_encoder import ObsEncoder
from learner.sequences import scan_tokens


class AgentNetworks(Protocol):
    """The parts of the SOS-MARL networks a per-agent view reads; ``learner.policy.Policy`` has them.

    A protocol rather than the Policy class itself: the Policy's own Q acting calls :func:`agent_q`, so an
    import of ``learner.policy`` here would close a circle of files.
    """

    obs_encoder: ObsEncoder
    group_encoder: GroupEncoder
    actor: SequentialActor
    critic: GroupCritic

    def available_actions(self, grid: torch.Tensor, index: torch.Tensor) -> torch.Tensor | None:
        """bool [G, K, A] available actions of the agents ``index`` [G, K] of grid [B, C, 11, 11] (None: all)."""

    @property
    def memory_size(self) -> int:
        """Dg: the memory's part of the recurrent state."""

    def tokens(self, codes: torch.Tensor, recurrent: torch.Tensor, agent: torch.Tensor | None = None
               ) -> tuple[torch.Tensor, torch.Tensor]:
        """codes [B, d], recurrent state [B, Dr], agent indices [B] -> the group encoder's tokens [B, d] and the
        next state."""


def agent_encodings(
    policy: AgentNetworks, grid: torch.Tensor, box_mask: torch.Tensor, recurrent: torch.Tensor | None = None,
    agent: torch.Tensor | None = None, starts: torch.Tensor | None = None, sequence: int = 0,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """grid uint8 [B, C, 11, 11], box_mask bool [B, x], the recurrent state each agent acts with [B, Dr] (None:
    width 0; ``model.recurrent``), each agent's index in its copy int64 [B] (``model.agent_ids``) -> encodings
    [B, 1, d], the all-true mask [B, 1] and the next recurrent state [B, Dr]. ``sequence`` L > 0: the B agents
    are L consecutive steps of M agents, time-major [L, M], and the memory runs along them from step 0's state,
    reset to the stored one where ``starts`` (bool [B]) marks an episode's start (``learner.sequences``)."""
    codes = policy.obs_encoder(grid, box_mask)  # [B, d]
    if recurrent is None:
        recurrent = torch.zeros(codes.shape[0], 0, device=codes.device)
    if sequence:
        if starts is None:
            raise ValueError("a sequence needs its episode starts")
        codes, state = scan_tokens(policy.tokens, policy.memory_size, sequence, codes, recurrent, agent, starts)
    else:
        codes, state = policy.tokens(codes, recurrent, agent)
    mask = torch.ones(codes.shape[0], 1, dtype=torch.bool, device=codes.device)
    return policy.group_encoder(codes[:, None], mask), mask, state


def allowed_actions(policy: AgentNetworks, grid: torch.Tensor) -> torch.Tensor | None:
    """bool [B, 1, A] available actions of every agent (None when ``mask_wall_moves`` is off)."""
    index = torch.arange(grid.shape[0], device=grid.device)[:, None]
    return policy.available_actions(grid, index)


def actor_logits(
    policy: AgentNetworks, grid: torch.Tensor, box_mask: torch.Tensor, recurrent: torch.Tensor | None = None,
    agent: torch.Tensor | None = None, starts: torch.Tensor | None = None, sequence: int = 0,
) -> torch.Tensor:
    """Per-agent actor logits [B, A] (unavailable actions masked; ``recurrent`` [B, Dr], ``agent`` [B] and a
    ``sequence`` with its ``starts`` as in :func:`agent_encodings`)."""
    encoded, mask, _ = agent_encodings(policy, grid, box_mask, recurrent, agent, starts, sequence)
    start_only = torch.zeros(mask.shape, dtype=torch.long, device=grid.device)  # a group of one: no previous action
    return policy.actor(encoded, mask, start_only, allowed_actions(policy, grid))[:, 0]


def agent_q(
    policy: AgentNetworks, grid: torch.Tensor, box_mask: torch.Tensor, recurrent: torch.Tensor | None = None,
    agent: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor]:
    """Per-agent Q(o_i, .) [B, A], the encodings [B, 1, d] (the mixer's group states), the available actions
    [B, A] (None: all) and the next recurrent state [B, Dr] (``recurrent``, ``agent`` as in
    :func:`agent_encodings`)."""
    encoded, mask, state = agent_encodings(policy, grid, box_mask, recurrent, agent)
    start_only = torch.zeros(mask.shape, dtype=torch.long, device=grid.device)
    q = policy.critic(encoded, mask, start_only)[:, 0]  # [B, A]
    allowed = allowed_actions(policy, grid)
    return q, encoded, None if allowed is None else allowed[:, 0], state
