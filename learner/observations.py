"""A flat agent batch's observations, prepared once: what every pass over a trajectory batch starts from.

Two steps of a forward pass depend on no weight: the observation encoder's patch gather
(:meth:`learner.networks.obs_encoder.ObsEncoder.patches`) and the available actions read off the wall
channel (:func:`learner.networks.action_mask.wall_moves_allowed`). The learner passes over each state of a
batch five or more times per update (targets, the pre-pass, the epochs, the critic replay), so it makes
both once when the batch arrives and indexes them per pass (docs/PERFORMANCE.md).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from learner.config import ConfigError, ModelConfig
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
    sequence: int = 0
    """L > 0: the B agents are M = B / L agents over L consecutive steps, time-major [L, M], and the memory
    runs along them from step 0's recurrent state (``learner.sequences``); 0: B independent rows, each from
    its own recurrent state."""
    starts: torch.Tensor | None = None
    """bool [B] with ``sequence``: the agent's episode starts at this step (its memory is reset there)."""

    @property
    def size(self) -> int:
        return int(self.patches.shape[0])

    def take(self, agents: torch.Tensor) -> AgentObservations:
        """The agents ``agents`` (int64 [B']) of this batch, in that order (independent rows: see
        :meth:`as_sequence`)."""
        return AgentObservations(
            self.patches.index_select(0, agents),
            self.box_mask.index_select(0, agents),
            None if self.allowed is None else self.allowed.index_select(0, agents),
            self.recurrent.index_select(0, agents),
            self.agent.index_select(0, agents),
        )

    def as_sequence(self, length: int, starts: torch.Tensor) -> AgentObservations:
        """These agents read as ``length`` consecutive steps, time-major (``sequence``); starts bool [B]."""
        if length < 1 or self.size % length or starts.shape != (self.size,):
            raise ValueError(f"{self.size} agents with {tuple(starts.shape)} starts are not {length} steps of a "
                             "sequence")
        return replace(self, sequence=length, starts=starts.bool())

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


def check_act_inputs(
    model: ModelConfig, grid: torch.Tensor, box_mask: torch.Tensor, agent_pos: np.ndarray
) -> tuple[int, int]:
    """The [E, N] of one decision's inputs to ``Policy.act`` (grid [E, N, C, 11, 11] or flat [E*N, C, 11, 11],
    box_mask [E, N, x] or [E*N, x], agent_pos [E, N, 2]: docs/INTERFACES.md), or a ConfigError naming the
    wrong one."""
    if agent_pos.ndim != 3 or agent_pos.shape[2] != 2:
        raise ConfigError(f"agent_pos must have shape [E, N, 2], got {agent_pos.shape}")
    n_envs, n_agents = agent_pos.shape[:2]
    lead = grid.shape[:2] if grid.ndim == 5 else grid.shape[:1]
    if grid.ndim not in (4, 5) or lead not in ((n_envs, n_agents), (n_envs * n_agents,)):
        raise ConfigError(
            f"grid must have shape [E, N, C, 11, 11] or [E*N, C, 11, 11] with [E, N] = {(n_envs, n_agents)} "
            f"of agent_pos, got {tuple(grid.shape)}"
        )
    ids = model.agent_ids
    if ids and n_agents > ids:
        raise ConfigError(f"this policy knows {ids} agent indices (model.agent_ids) and cannot play {n_agents} agents")
    x = model.obs_boxes
    if box_mask.shape not in ((n_envs, n_agents, x), (n_envs * n_agents, x)):
        raise ConfigError(f"box_mask must have shape [E, N, x] or [E*N, x] with [E, N] = {(n_envs, n_agents)}, "
                          f"x = {x}, got {tuple(box_mask.shape)}")
    return n_envs, n_agents
