"""Group encoder (paper Fig. 2): a transformer encoder over a group's codes in decision order.

Input: the codes f of a group's members gathered in decision order into a
padded [G, K, d] tensor with a mask; output f'_1..f'_K [G, K, d], each fusing
its agent's code with the rest of the group (self-attention over the valid
members only, pre-LayerNorm blocks). No positional encoding: the tokens carry
their agent's own code and the decoders' causal masks carry the order, so
groups of any size (single mode: every agent of a copy) use one set of weights.

The auxiliary head reconstructs each agent's state features from f'_i
(paper eq. 1; targets from :mod:`learner.state_features`).
"""

from __future__ import annotations

import torch
from torch import nn

from learner.config import ModelConfig
from learner.networks.attention import FeedForward, MultiHeadAttention, key_padding_mask
from learner.precision import float32
from learner.state_features import AUX_STATE_DIM


class EncoderBlock(nn.Module):
    """Pre-LN transformer block: x + SelfAttn(LN x), then x + MLP(LN x)."""

    def __init__(self, dim: int, heads: int, mlp_ratio: int) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = MultiHeadAttention(dim, heads)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = FeedForward(dim, mlp_ratio)

    def forward(self, x: torch.Tensor, attn_mask: torch.Tensor) -> torch.Tensor:
        x = x + self.attn.self_attention(self.norm1(x), attn_mask)
        return x + self.mlp(self.norm2(x))


class GroupEncoder(nn.Module):
    """codes [G, K, d], mask bool [G, K] -> f' [G, K, d]; ``reconstruct`` f' -> [G, K, AUX_STATE_DIM]."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        d = config.embed_dim
        self.blocks = nn.ModuleList(
            EncoderBlock(d, config.num_heads, config.mlp_ratio) for _ in range(config.encoder_layers)
        )
        self.norm = nn.LayerNorm(d)
        self.aux_head = nn.Sequential(nn.Linear(d, d), nn.GELU(approximate="tanh"), nn.Linear(d, AUX_STATE_DIM))

    def forward(self, codes: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        x = codes
        if self.blocks:
            attn_mask = key_padding_mask(mask)  # [G, 1, 1, K]
            for block in self.blocks:
                x = block(x, attn_mask)
        return self.norm(x)

    def reconstruct(self, encoded: torch.Tensor) -> torch.Tensor:
        """Auxiliary state reconstruction s'_i from f'_i: [G, K, d] -> [G, K, AUX_STATE_DIM]."""
        return float32(self.aux_head, encoded)
