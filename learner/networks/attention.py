"""Multi-head attention and the transformer MLP shared by the group encoder and the decoders.

Attention runs through ``F.scaled_dot_product_attention``; masks are boolean
with True = "may attend". Keys and values can be projected once and reused
(cross-attention to a group's encoding, or a decoder's KV cache).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class MultiHeadAttention(nn.Module):
    """Scaled dot-product attention with ``heads`` heads of width d / heads."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"dim {dim} is not divisible by heads {heads}")
        self.heads = heads
        self.head_dim = dim // heads
        self.q_proj = nn.Linear(dim, dim)
        self.kv_proj = nn.Linear(dim, 2 * dim)
        self.out_proj = nn.Linear(dim, dim)

    def split(self, x: torch.Tensor) -> torch.Tensor:
        # [G, L, d] -> [G, h, L, d/h]
        g, length, _ = x.shape
        return x.view(g, length, self.heads, self.head_dim).transpose(1, 2)

    def project_kv(self, source: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Keys and values of ``source`` [G, S, d] -> two [G, h, S, d/h]."""
        k, v = self.kv_proj(source).chunk(2, dim=-1)
        return self.split(k), self.split(v)

    def attend(
        self,
        query_source: torch.Tensor,
        k: torch.Tensor,
        v: torch.Tensor,
        mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """query_source [G, L, d] attends over k, v [G, h, S, d/h]; mask bool broadcastable to [G, h, L, S]."""
        q = self.split(self.q_proj(query_source))
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
        g, _, length, _ = out.shape
        return self.out_proj(out.transpose(1, 2).reshape(g, length, self.heads * self.head_dim))

    def forward(self, x: torch.Tensor, source: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """x [G, L, d] attends over source [G, S, d] -> [G, L, d]."""
        k, v = self.project_kv(source)
        return self.attend(x, k, v, mask)


class FeedForward(nn.Module):
    """Transformer MLP: d -> ratio*d -> d with GELU."""

    def __init__(self, dim: int, ratio: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(dim, ratio * dim), nn.GELU(), nn.Linear(ratio * dim, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


def key_padding_mask(mask: torch.Tensor) -> torch.Tensor:
    """bool [G, S] (True = real key) -> bool [G, 1, 1, S] for scaled_dot_product_attention."""
    return mask[:, None, None, :]


def causal_mask(length: int, device: torch.device) -> torch.Tensor:
    """bool [L, L]: position m may attend to positions <= m."""
    return torch.ones(length, length, dtype=torch.bool, device=device).tril()
