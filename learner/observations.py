"""A flat agent batch's observations, prepared once: what every pass over a trajectory batch starts from.

Two steps of a forward pass depend on no weight: the observation encoder's patch gather
(:meth:`learner.networks.obs_encoder.ObsEncoder.patches`) and the available actions read off the wall
channel (:func:`learner.networks.action_mask.wall_moves_allowed`). The learner passes over each state of a
batch five or more times per update (targets, the pre-pass, the epochs, the critic replay), so it makes
both once when the batch arrives and indexes them per pass (docs/PERFORMANCE.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from learner.networks.action_mask import wall_moves_allowed
from learner.networks.obs_encoder import ObsEncoder


@dataclass(frozen=True)
class AgentObservations:
    """B agents' observations in the encoder's input layout."""

    patches: torch.Tensor
    """uint8 [B, 144 C]: the patch gather of the observation grids."""
    box_mask: torch.Tensor
    """bool [B, x]: which box slots hold a box."""
    allowed: torch.Tensor | None
    """bool [B, A]: the available actions (None when ``mask_wall_moves`` is off: every action is)."""
    recurrent: torch.Tensor
    """float32 [B, Dr]: the recurrent state h_{t-1} each agent acted with (``ModelConfig.recurrent``; Dr = 0
    without it)."""
    agent: torch.Tensor
    """int64 [B]: each agent's index in its copy (``ModelConfig.agent_ids``)."""

    @property
    def size(self) -> int:
        return int(self.patches.shape[0])

    def take(self, agents: torch.Tensor) -> AgentObservations:
        """The agents ``agents`` (int64 [B']) of this batch, in that order."""
        return AgentObservations(
            self.patches.index_select(0, agents),
            self.box_mask.index_select(0, agents),
            None if self.allowed is None else self.allowed.index_select(0, agents),
            self.recurrent.index_select(0, agents),
            self.agent.index_select(0, agents),
        )

    @staticmethod
    def cat(parts: list[AgentObservations]) -> AgentObservations:
        """The agents of ``parts`` one after the other."""
        allowed = None if parts[0].allowed is None else torch.cat([p.allowed for p in parts])  # type: ignore[misc]
        return AgentObservations(torch.cat([p.patches for p in parts]), torch.cat([p.box_mask for p in parts]),
                                 allowed, torch.cat([p.recurrent for p in parts]), torch.cat([p.agent for p in parts]))


def agent_indices(n_rows: int, n_agents: int, device: torch.device) -> torch.Tensor:
    """int64 [R * N]: each agent's index in its copy, in the flat agent layout b = r * N + i."""
    return torch.arange(n_agents, device=device).repeat(n_rows)


def prepare_observations(
    encoder: ObsEncoder, grid: torch.Tensor, box_mask: torch.Tensor, mask_wall_moves: bool,
    recurrent: torch.Tensor | None = None, agent: torch.Tensor | None = None,
) -> AgentObservations:
    """grid uint8 [B, C, 11, 11], box_mask bool [B, x], recurrent float [B, Dr] (None: width 0), agent int64 [B]
    (None: zeros) -> :class:`AgentObservations`."""
    if recurrent is None:
        recurrent = torch.zeros(grid.shape[0], 0, device=grid.device)
    if agent is None:
        agent = torch.zeros(grid.shape[0], dtype=torch.long, device=grid.device)
    return AgentObservations(
        encoder.patches(grid), box_mask.bool(), wall_moves_allowed(grid) if mask_wall_moves else None,
        recurrent.float(), agent.long(),
    )
