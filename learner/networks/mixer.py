"""QMIX-style monotonic mixer of any number of groups' Q_g into Q_tot (paper eq. 3), and target copies.

For the groups g of one state b (``group_env[g] = b``), with group state S_g
(the masked mean of the group's encoding f') and global-state code s_b:

    W1_g   = |hyper_w1([S_g, s_b])|                         in R^H, >= 0
    hidden = ELU(b1(s_b) + sum_{g in b} Q_g * W1_g)         in R^H
    Q_tot  = |hyper_w2(s_b)| . hidden + b2(s_b)

W1 carries the group weights (one row per group, however many groups a state
has this step), W2 the state information. ELU is increasing and every weight
on a path from Q_g is >= 0, so dQ_tot/dQ_g >= 0 for every group: the greedy
joint action of each group maximises Q_tot. The sum over groups is one
``index_add`` over the flat group batch, so every group of every state of a
minibatch mixes in one pass.
"""

from __future__ import annotations

import copy
from typing import TypeVar

import torch
import torch.nn.functional as F
from torch import nn

from learner.config import ConfigError, ModelConfig

M = TypeVar("M", bound=nn.Module)


class GroupMixer(nn.Module):
    """q_group [G], group_state [G, d], group_env int64 [G], state [Bs, ds] -> q_tot [Bs]."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        d, ds, hidden = config.embed_dim, config.state_dim, config.mixer_hidden
        self.hyper_w1 = nn.Sequential(nn.Linear(d + ds, hidden), nn.ReLU(), nn.Linear(hidden, hidden))
        self.hyper_b1 = nn.Linear(ds, hidden)
        self.hyper_w2 = nn.Sequential(nn.Linear(ds, hidden), nn.ReLU(), nn.Linear(hidden, hidden))
        self.hyper_b2 = nn.Sequential(nn.Linear(ds, hidden), nn.ReLU(), nn.Linear(hidden, 1))

    def forward(
        self,
        q_group: torch.Tensor,
        group_state: torch.Tensor,
        group_env: torch.Tensor,
        state: torch.Tensor,
    ) -> torch.Tensor:
        state_of_group = state[group_env]  # [G, ds]
        w1 = self.hyper_w1(torch.cat([group_state, state_of_group], dim=-1)).abs()  # [G, H]
        mixed = self.hyper_b1(state).index_add(0, group_env, q_group[:, None] * w1)  # [Bs, H]
        hidden = F.elu(mixed)
        w2 = self.hyper_w2(state).abs()  # [Bs, H]
        return (hidden * w2).sum(-1) + self.hyper_b2(state)[:, 0]


def group_states(encoded: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """S_g: masked mean of a group's encoding, [G, K, d] and mask [G, K] -> [G, d]."""
    weight = mask.to(encoded.dtype)[..., None]
    return (encoded * weight).sum(1) / weight.sum(1).clamp(min=1.0)


def make_target(module: M) -> M:
    """A frozen deep copy of ``module`` for TD targets (no gradients, eval mode)."""
    target = copy.deepcopy(module)
    target.requires_grad_(False)
    return target.eval()


@torch.no_grad()
def update_target(target: nn.Module, online: nn.Module, rate: float = 1.0) -> None:
    """Move target parameters towards online ones: p_t <- (1 - rate) p_t + rate p (rate 1 = hard copy)."""
    if not 0.0 < rate <= 1.0:
        raise ConfigError(f"target update rate must lie in (0, 1], got {rate}")
    for p_target, p_online in zip(target.parameters(), online.parameters(), strict=True):
        p_target.lerp_(p_online, rate)
    for b_target, b_online in zip(target.buffers(), online.buffers(), strict=True):
        b_target.copy_(b_online)
