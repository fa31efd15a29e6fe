"""Causal sequential decoder shared by the actor and the critic (each owns one instance).

Token m (0-based decision position) of a group is

    x_m = E[a_{m-1}] + P f'_{m-1} + S f'_m,    with E[start] and f'_{-1} = 0 for the leader,

so it carries the previous agent's action bound to that agent's encoding and
its own agent's encoding. Each pre-LN block applies causal self-attention
over tokens 0..m, cross-attention to the whole group encoding f'_1..f'_K
(key padding mask: the group's joint observation o_g), then an MLP. The
hidden state h_m therefore depends on o_g and a_{1:m-1} only.

Training runs all K positions in one pass with a causal mask
(:meth:`CausalDecoder.forward`). Acting runs K steps (:meth:`start`,
:meth:`step`): each step appends its keys/values to a per-layer cache and
attends over the cached ones, so step m costs O(m) attention plus O(1)
projections instead of a full pass over m tokens. Padded positions sit at
the end of each row, so the causal mask alone keeps them from every valid
position's self-attention.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from learner.config import ModelConfig
from learner.networks.attention import FeedForward, MultiHeadAttention, causal_mask, key_padding_mask


class DecoderBlock(nn.Module):
    """Causal self-attention, cross-attention to the group encoding, MLP (pre-LN, residual)."""

    def __init__(self, dim: int, heads: int, mlp_ratio: int) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.self_attn = MultiHeadAttention(dim, heads)
        self.norm2 = nn.LayerNorm(dim)
        self.cross_attn = MultiHeadAttention(dim, heads)
        self.norm3 = nn.LayerNorm(dim)
        self.mlp = FeedForward(dim, mlp_ratio)


@dataclass
class DecoderCache:
    """Per-layer state of autoregressive decoding for G groups of up to K positions."""

    memory: torch.Tensor
    """[G, K, d]: the group encoding f'."""
    memory_mask: torch.Tensor
    """bool [G, 1, 1, K]: key padding mask of the cross-attention."""
    cross_kv: list[tuple[torch.Tensor, torch.Tensor]]
    """Per layer: cross-attention keys and values of the memory, [G, h, K, d/h] each."""
    self_k: list[torch.Tensor]
    """Per layer: self-attention keys of positions decoded so far, [G, h, K, d/h] (filled up to step)."""
    self_v: list[torch.Tensor]
    """Per layer: self-attention values, as self_k."""


class CausalDecoder(nn.Module):
    """memory f' [G, K, d], mask [G, K], actions [G, K] -> hidden h [G, K, d] (h_m sees a_{1:m-1})."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        d = config.embed_dim
        self.start_index = config.num_actions
        self.action_embed = nn.Embedding(config.num_actions + 1, d)  # last row: the start token
        self.prev_proj = nn.Linear(d, d, bias=False)
        self.self_proj = nn.Linear(d, d)
        self.blocks = nn.ModuleList(
            DecoderBlock(d, config.num_heads, config.mlp_ratio) for _ in range(config.decoder_layers)
        )
        self.norm = nn.LayerNorm(d)

    def tokens(self, memory: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Shifted inputs x [G, K, d] of teacher forcing from memory [G, K, d] and actions [G, K]."""
        g = actions.shape[0]
        start = torch.full((g, 1), self.start_index, dtype=torch.long, device=actions.device)
        shifted = torch.cat([start, actions[:, :-1].long()], dim=1)  # [G, K]: start, a_1 .. a_{K-1}
        prev = torch.cat([torch.zeros_like(memory[:, :1]), memory[:, :-1]], dim=1)  # f'_{m-1}
        return self.action_embed(shifted) + self.prev_proj(prev) + self.self_proj(memory)

    def forward(self, memory: torch.Tensor, mask: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        x = self.tokens(memory, actions)
        k = memory.shape[1]
        causal = causal_mask(k, memory.device)  # [K, K]
        cross = key_padding_mask(mask)  # [G, 1, 1, K]
        for block in self.blocks:
            h = block.norm1(x)
            x = x + block.self_attn(h, h, causal)
            x = x + block.cross_attn(block.norm2(x), memory, cross)
            x = x + block.mlp(block.norm3(x))
        return self.norm(x)

    def start(self, memory: torch.Tensor, mask: torch.Tensor) -> DecoderCache:
        """Prepare cached decoding of memory [G, K, d] with mask [G, K]."""
        g, k, _ = memory.shape
        cross_kv = [block.cross_attn.project_kv(memory) for block in self.blocks]
        heads = self.blocks[0].self_attn.heads
        head_dim = self.blocks[0].self_attn.head_dim
        shape = (g, heads, k, head_dim)
        return DecoderCache(
            memory=memory,
            memory_mask=key_padding_mask(mask),
            cross_kv=cross_kv,
            self_k=[memory.new_empty(shape) for _ in self.blocks],
            self_v=[memory.new_empty(shape) for _ in self.blocks],
        )

    def step(self, cache: DecoderCache, position: int, prev_action: torch.Tensor | None) -> torch.Tensor:
        """Hidden state h_m [G, d] of position m given a_{m-1} [G] (None at m = 0)."""
        memory = cache.memory
        own = memory[:, position : position + 1]  # [G, 1, d]
        if position == 0:
            start = torch.full((memory.shape[0], 1), self.start_index, dtype=torch.long, device=memory.device)
            x = self.action_embed(start) + self.self_proj(own)
        else:
            if prev_action is None:
                raise ValueError(f"decoder step {position} needs the previous agent's action")
            prev = memory[:, position - 1 : position]
            x = self.action_embed(prev_action.long()[:, None]) + self.prev_proj(prev) + self.self_proj(own)
        for layer, block in enumerate(self.blocks):
            h = block.norm1(x)  # [G, 1, d]
            k_new, v_new = block.self_attn.project_kv(h)  # [G, h, 1, d/h]
            cache.self_k[layer][:, :, position : position + 1] = k_new
            cache.self_v[layer][:, :, position : position + 1] = v_new
            keys = cache.self_k[layer][:, :, : position + 1]
            values = cache.self_v[layer][:, :, : position + 1]
            x = x + block.self_attn.attend(h, keys, values)
            ck, cv = cache.cross_kv[layer]
            x = x + block.cross_attn.attend(block.norm2(x), ck, cv, cache.memory_mask)
            x = x + block.mlp(block.norm3(x))
        return self.norm(x)[:, 0]
