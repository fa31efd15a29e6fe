"""Tensors the learner derives from the global state S (docs/INTERFACES.md, ``GlobalState``).

Two uses:

* entity sets for the global-state encoder of the mixer (scales to any N, M):
  agents (position / map size, one-hot last action) and boxes (anchor / map
  size, log-scaled potential), live boxes masked in;
* the per-agent state features s_i that the group encoder's auxiliary head
  reconstructs (paper eq. 1). s_i describes what the group's joint
  observation can reveal about agent i: its offset from the group's centroid
  and the offset to, window-visibility of and potential of its nearest live
  box. Inputs are batches B of states (e.g. B = T*E flattened).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from env_server.constants import NUM_ACTIONS, WINDOW

AGENT_FEATURES = 2 + NUM_ACTIONS
"""Per-agent entity features: row/H, col/W, one-hot last action."""
BOX_FEATURES = 3
"""Per-box entity features: row/H, col/W, log-scaled potential."""
AUX_STATE_DIM = 6
"""Per-agent auxiliary target: group-centroid offset (2), nearest-box offset (2), box in window, box potential."""

_HALF = WINDOW // 2


@dataclass(frozen=True)
class EntitySets:
    """The global state as entity sets with masks."""

    agents: torch.Tensor
    """float [B, N, AGENT_FEATURES]."""
    boxes: torch.Tensor
    """float [B, M, BOX_FEATURES]."""
    box_mask: torch.Tensor
    """bool [B, M]: True for boxes not yet delivered."""


def _scaled_potential(potential: torch.Tensor, height: int, width: int) -> torch.Tensor:
    # Potentials span 0 .. ~H*W pushes (UNREACHABLE for stuck boxes): log scale, clipped to [0, 1].
    return (torch.log1p(potential.float().clamp(min=0)) / math.log1p(height * width)).clamp(max=1.0)


def entity_sets(
    agent_pos: torch.Tensor,
    last_action: torch.Tensor,
    box_pos: torch.Tensor,
    delivered: torch.Tensor,
    potential: torch.Tensor,
    height: int,
    width: int,
) -> EntitySets:
    """agent_pos [B, N, 2], last_action [B, N], box_pos [B, M, 2], delivered [B, M], potential [B, M]."""
    scale = agent_pos.new_tensor([height, width], dtype=torch.float32)
    actions = torch.nn.functional.one_hot(last_action.long().clamp(0, NUM_ACTIONS - 1), NUM_ACTIONS).float()
    agents = torch.cat([agent_pos.float() / scale, actions], dim=-1)
    live = ~delivered.bool()
    boxes = torch.cat(
        [box_pos.float() / scale, _scaled_potential(potential, height, width)[..., None]], dim=-1
    ) * live[..., None]
    return EntitySets(agents=agents, boxes=boxes, box_mask=live)


def nearest_box_features(
    agent_pos: torch.Tensor,
    box_pos: torch.Tensor,
    delivered: torch.Tensor,
    potential: torch.Tensor,
    height: int,
    width: int,
) -> torch.Tensor:
    """Per agent: offset to the nearest live box, in-window flag, potential -> float [B, N, 4].

    Distance is Chebyshev from the agent to the box's 2x2 footprint (ties by
    box id, as in the observation's slot order); the offset (to the footprint
    centre) is clipped to the window and divided by its half side; all four
    features are 0 when no box is live.
    """
    centre = box_pos.float() + 0.5  # [B, M, 2]
    delta = centre[:, None, :, :] - agent_pos.float()[:, :, None, :]  # [B, N, M, 2]
    cheb = (delta.abs() - 0.5).clamp(min=0).amax(-1)  # [B, N, M]
    live = ~delivered.bool()  # [B, M]
    cheb = cheb.masked_fill(~live[:, None, :], float("inf"))
    if cheb.shape[-1] == 0:
        return agent_pos.new_zeros((*agent_pos.shape[:2], 4), dtype=torch.float32)
    dist, nearest = cheb.min(-1)  # [B, N]
    found = torch.isfinite(dist)
    offset = torch.gather(delta, 2, nearest[..., None, None].expand(-1, -1, 1, 2)).squeeze(2)
    offset = offset.clamp(-_HALF, _HALF) / _HALF
    pot = torch.gather(_scaled_potential(potential, height, width), 1, nearest)
    visible = (dist <= _HALF) & found
    feats = torch.cat([offset, visible.float()[..., None], pot[..., None]], dim=-1)
    return feats * found.float()[..., None]


def aux_state_targets(agent_pos: torch.Tensor, box_features: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """s_i for eq. 1 in group layout.

    agent_pos [G, K, 2] and box_features [G, K, 4] gathered by the group
    index, mask bool [G, K] -> float [G, K, AUX_STATE_DIM]: (position - group
    centroid) / half window, clipped to [-1, 1], then the box features.
    """
    weight = mask.float()[..., None]  # [G, K, 1]
    pos = agent_pos.float()
    centroid = (pos * weight).sum(1, keepdim=True) / weight.sum(1, keepdim=True).clamp(min=1.0)
    rel = ((pos - centroid) / _HALF).clamp(-1.0, 1.0)
    return torch.cat([rel, box_features.float()], dim=-1) * weight
