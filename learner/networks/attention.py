"""Multi-head attention and the transformer MLP shared by the group encoder and the decoders.

One fused input projection W_in = [W_q; W_k; W_v] (as in ``nn.MultiheadAttention``):
self-attention projects q, k and v in one matmul; cross-attention projects q
from the queries and k, v from the source with row slices of the same weight.
Keys and values can be projected once and reused (cross-attention to a
group's encoding, a decoder's KV cache). Attention runs through
``F.scaled_dot_product_attention``; masks are boolean, True = "may attend".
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
        self.dim = dim
        self.heads = heads
        self.head_dim = dim // heads
        self.in_proj = nn.Linear(dim, 3 * dim)
        self.out_proj = nn.Linear(dim, dim)

    def split(self, x: torch.Tensor) -> torch.Tensor:
        # [G, L, d] -> [G, h, L, d/h]
        g, length, _ = x.shape
        return x.view(g, length, self.heads, self.head_dim).transpose(1, 2)

    def project_qkv(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Self-attention q, k, v of x [G, L, d] in one matmul -> three [G, h, L, d/h]."""
        q, k, v = self.in_proj(x).chunk(3, dim=-1)
        return self.split(q), self.split(k), self.split(v)

    def project_q(self, x: torch.Tensor) -> torch.Tensor:
        """Queries of x [G, L, d] -> [G, h, L, d/h]."""
        d = self.dim
        return self.split(F.linear(x, self.in_proj.weight[:d], self.in_proj.bias[:d]))

    def project_kv(self, source: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Keys and values of source [G, S, d] -> two [G, h, S, d/h]."""
        d = self.dim
        k, v = F.linear(source, self.in_proj.weight[d:], self.in_proj.bias[d:]).chunk(2, dim=-1)
        return self.split(k), self.split(v)

    def attend(
        self,
        q: torch.Tensor,
        k: torch.Tensor,
        v: torch.Tensor,
        mask: torch.Tensor | None = None,
        causal: bool = False,
    ) -> torch.Tensor:
        """Projected q [G, h, L, d/h] over k, v [G, h, S, d/h] -> [G, L, d].

        mask: bool broadcastable to [G, h, L, S]; causal: query m sees keys <= m (L = S).
        """
        if q.dtype == torch.bfloat16:
            out = explicit_attention(q, k, v, mask, causal)
        else:
            out = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, is_causal=causal)
        g, _, length, _ = out.shape
        return self.out_proj(out.transpose(1, 2).reshape(g, length, self.dim))

    def attend_one(self, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
        """One query per row: q [G, h, d/h] over k, v [G, h, S, d/h] with additive bias [G, S] -> [G, d].

        Same maths as :meth:`attend` with L = 1 and a mask given as 0 / -inf bias, written out
        elementwise: a batched matrix-vector product per (group, head) costs more in dispatch
        than in arithmetic (measured 1.3x faster than ``scaled_dot_product_attention`` at G >= 32).
        """
        scores = (q[:, :, None, :] * k).sum(-1) * self.head_dim**-0.5 + bias[:, None, :]  # [G, h, S]
        weights = torch.softmax(scores, dim=-1)
        out = (weights[..., None] * v).sum(-2)  # [G, h, d/h]
        return self.out_proj(out.reshape(q.shape[0], self.dim))

    def self_attention(self, x: torch.Tensor, mask: torch.Tensor | None = None, causal: bool = False) -> torch.Tensor:
        """x [G, L, d] attends over itself (masked, or causally) -> [G, L, d]."""
        return self.attend(*self.project_qkv(x), mask, causal)

    def cross_attention(self, x: torch.Tensor, source: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """x [G, L, d] attends over source [G, S, d] -> [G, L, d]."""
        return self.attend(self.project_q(x), *self.project_kv(source), mask)


class FeedForward(nn.Module):
    """Transformer MLP: d -> ratio*d -> d with GELU (tanh form: 3x cheaper than erf on CPU, same shape)."""

    def __init__(self, dim: int, ratio: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, ratio * dim)
        self.fc2 = nn.Linear(ratio * dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(F.gelu(self.fc1(x), approximate="tanh"))


def explicit_attention(
    q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor | None = None, causal: bool = False
) -> torch.Tensor:
    """softmax(q k^T / sqrt(d/h) + mask) v written out: q [G, h, L, d/h], k, v [G, h, S, d/h] -> [G, h, L, d/h].

    The same maths as ``F.scaled_dot_product_attention``, for bfloat16: at a group's 2-8 keys the CPU's
    flash-attention kernel runs bf16 about 2x slower than fp32, two batched matmuls about 2x faster
    (forward + backward, G = 1024, measured in docs/PERFORMANCE.md)."""
    scores = (q @ k.transpose(-1, -2)) * q.shape[-1] ** -0.5  # [G, h, L, S]
    if causal:
        length, keys = scores.shape[-2:]
        mask = torch.ones(length, keys, dtype=torch.bool, device=q.device).tril()
    if mask is not None:
        scores = scores.masked_fill(~mask, float("-inf"))
    return torch.softmax(scores, dim=-1) @ v


def key_padding_mask(mask: torch.Tensor) -> torch.Tensor:
    """bool [G, S] (True = real key) -> bool [G, 1, 1, S] for scaled_dot_product_attention."""
    return mask[:, None, None, :]
