"""Global-state encoder for the mixer: entity sets of any size -> one vector s in R^{state_dim}.

The state is a set of agents and a set of boxes (:class:`learner.state_features.EntitySets`),
so one set of weights serves 4 agents and 1000 agents alike. Each entity goes
through a per-type MLP; each set is pooled by

* ``mean``: DeepSets, the masked mean and max of the set, or
* ``attention``: one learned query per set attending over the set (pooling by
  multi-head attention); a learned null entity keeps an empty set well defined;

and an MLP merges the pooled sets and the fraction of live boxes.
Cost O(N + M) per state.
"""

from __future__ import annotations

import torch
from torch import nn

from learner.config import ModelConfig, StatePooling
from learner.networks.attention import MultiHeadAttention, key_padding_mask
from learner.state_features import AGENT_FEATURES, BOX_FEATURES, EntitySets


def _mlp(inp: int, out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(inp, out), nn.ReLU(), nn.Linear(out, out))


class SetPool(nn.Module):
    """Pool a masked set [B, S, D] -> [B, D] (or [B, 2D] for mean+max)."""

    def __init__(self, dim: int, heads: int, pooling: StatePooling) -> None:
        super().__init__()
        self.pooling = pooling
        if pooling is StatePooling.ATTENTION:
            self.query = nn.Parameter(torch.randn(1, 1, dim) / dim**0.5)
            self.null = nn.Parameter(torch.zeros(1, 1, dim))
            self.attn = MultiHeadAttention(dim, heads)

    @property
    def width_factor(self) -> int:
        return 2 if self.pooling is StatePooling.MEAN else 1

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        b = x.shape[0]
        if self.pooling is StatePooling.MEAN:
            weight = mask.to(x.dtype)[..., None]  # [B, S, 1]
            mean = (x * weight).sum(1) / weight.sum(1).clamp(min=1.0)
            peak = x.masked_fill(~mask[..., None], float("-inf")).amax(1) if x.shape[1] else x.new_zeros(b, x.shape[2])
            return torch.cat([mean, torch.nan_to_num(peak, neginf=0.0)], dim=-1)
        items = torch.cat([self.null.expand(b, -1, -1), x], dim=1)  # [B, S+1, D]
        valid = torch.cat([torch.ones_like(mask[:, :1]), mask], dim=1)
        return self.attn.cross_attention(self.query.expand(b, -1, -1), items, key_padding_mask(valid))[:, 0]


class GlobalStateEncoder(nn.Module):
    """EntitySets (agents [B, N, Fa], boxes [B, M, Fb], box_mask [B, M]) -> s [B, state_dim]."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        ds = config.state_dim
        heads = config.num_heads if ds % config.num_heads == 0 else 1
        self.agent_mlp = _mlp(AGENT_FEATURES, ds)
        self.box_mlp = _mlp(BOX_FEATURES, ds)
        self.agent_pool = SetPool(ds, heads, config.state_pooling)
        self.box_pool = SetPool(ds, heads, config.state_pooling)
        pooled = (self.agent_pool.width_factor + self.box_pool.width_factor) * ds + 1
        self.merge = nn.Sequential(nn.Linear(pooled, ds), nn.ReLU(), nn.Linear(ds, ds))

    def forward(self, entities: EntitySets) -> torch.Tensor:
        agents = self.agent_mlp(entities.agents)  # [B, N, ds]
        boxes = self.box_mlp(entities.boxes)  # [B, M, ds]
        agent_mask = torch.ones(agents.shape[:2], dtype=torch.bool, device=agents.device)
        live = entities.box_mask
        live_fraction = live.float().mean(1, keepdim=True) if live.shape[1] else agents.new_zeros(agents.shape[0], 1)
        pooled = torch.cat([self.agent_pool(agents, agent_mask), self.box_pool(boxes, live), live_fraction], dim=-1)
        return self.merge(pooled)
