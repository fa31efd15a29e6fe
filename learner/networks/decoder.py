"""Causal sequential decoder shared by the actor and the critic (each owns one instance).

Token m (0-based decision position) of a group is

    x_m = E[a_{m-1}] + P f'_{m-1} + S f'_m,    with E[start] and f'_{-1} = 0 for the leader,

so it carries the previous agent's action bound to that agent's encoding and
its own agent's encoding. Each pre-LN block applies one masked attention
whose keys are the whole group encoding f'_1..f'_K (valid members only: the
group's joint observation o_g) together with the tokens 0..m (causal), then
an MLP. This is the decoder's masked self-attention over the shifted action
embeddings and its attention to the encoder output, fused into one softmax:
one attention call per block instead of two. The hidden state h_m therefore
depends on o_g and a_{1:m-1} only.

Training runs all K positions in one pass (:meth:`CausalDecoder.forward`).
Acting runs K steps (:meth:`start`, :meth:`step`): :meth:`start` projects the
action-free part of every token and the encoding's keys/values once into a
per-layer cache [G, h, 2K, d/h] (encoding in slots 0..K-1, tokens in
K..2K-1); step m writes its token's key/value into slot K+m and attends over
the cache, so it costs O(K) attention plus O(1) projections instead of a
full pass over m tokens. Padded positions sit at the end of each row, and
the mask keeps them out of every valid position's keys.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from learner.config import ModelConfig
from learner.networks.attention import FeedForward, MultiHeadAttention


def joint_mask(mask: torch.Tensor) -> torch.Tensor:
    """Keys each query may attend to: mask bool [G, K] -> bool [G, K (query), 2K (keys)].

    Keys 0..K-1 are the group encoding (valid members), keys K..2K-1 the tokens (causal).
    """
    g, k = mask.shape
    causal = torch.ones(k, k, dtype=torch.bool, device=mask.device).tril()
    return torch.cat([mask[:, None, :].expand(g, k, k), causal[None].expand(g, k, k)], dim=2)


class DecoderBlock(nn.Module):
    """Joint masked attention over (group encoding, causal tokens), then an MLP (pre-LN, residual)."""

    def __init__(self, dim: int, heads: int, mlp_ratio: int) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = MultiHeadAttention(dim, heads)
        self.memory_kv = nn.Linear(dim, 2 * dim)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = FeedForward(dim, mlp_ratio)

    def memory_keys(self, memory: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Keys and values of the group encoding [G, K, d] -> two [G, h, K, d/h]."""
        k, v = self.memory_kv(memory).chunk(2, dim=-1)
        return self.attn.split(k), self.attn.split(v)


@dataclass
class DecoderCache:
    """Per-layer state of autoregressive decoding for G groups of up to K positions."""

    base: torch.Tensor
    """[G, K, d]: P f'_{m-1} + S f'_m of every position (the action-free part of each token)."""
    step_bias: torch.Tensor
    """float [G, K, 2K]: 0 where a step may attend (:func:`joint_mask`), -inf elsewhere."""
    kv: list[torch.Tensor]
    """Per layer [G, 2, h, 2K, d/h]: keys (index 0) and values (1) of the encoding, then of the
    tokens decoded so far (zeros after)."""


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

    def base_tokens(self, memory: torch.Tensor) -> torch.Tensor:
        """P f'_{m-1} + S f'_m [G, K, d] (f'_{-1} = 0): every token's part that needs no action."""
        prev = self.prev_proj(memory[:, :-1])  # [G, K-1, d]
        return self.self_proj(memory) + torch.cat([torch.zeros_like(memory[:, :1]), prev], dim=1)

    def tokens(self, memory: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Shifted inputs x [G, K, d] of teacher forcing from memory [G, K, d] and actions [G, K]."""
        g = actions.shape[0]
        start = torch.full((g, 1), self.start_index, dtype=torch.long, device=actions.device)
        shifted = torch.cat([start, actions[:, :-1].long()], dim=1)  # [G, K]: start, a_1 .. a_{K-1}
        return self.action_embed(shifted) + self.base_tokens(memory)

    def forward(self, memory: torch.Tensor, mask: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        x = self.tokens(memory, actions)
        attn_mask = joint_mask(mask)[:, None]  # [G, 1, K, 2K]
        for block in self.blocks:
            mem_k, mem_v = block.memory_keys(memory)
            q, k, v = block.attn.project_qkv(block.norm1(x))
            keys, values = torch.cat([mem_k, k], dim=2), torch.cat([mem_v, v], dim=2)  # [G, h, 2K, d/h]
            x = x + block.attn.attend(q, keys, values, attn_mask)
            x = x + block.mlp(block.norm2(x))
        return self.norm(x)

    def start(self, memory: torch.Tensor, mask: torch.Tensor) -> DecoderCache:
        """Prepare cached decoding of memory [G, K, d] with mask [G, K]."""
        kv = []
        for block in self.blocks:
            mem_kv = torch.stack(block.memory_keys(memory), dim=1)  # [G, 2, h, K, d/h]
            kv.append(torch.cat([mem_kv, torch.zeros_like(mem_kv)], dim=3))
        bias = torch.zeros(mask.shape[0], mask.shape[1], 2 * mask.shape[1], dtype=memory.dtype, device=memory.device)
        bias.masked_fill_(~joint_mask(mask), float("-inf"))
        return DecoderCache(base=self.base_tokens(memory), step_bias=bias, kv=kv)

    def step(self, cache: DecoderCache, position: int, prev_action: torch.Tensor | None) -> torch.Tensor:
        """Hidden state h_m [G, d] of position m given a_{m-1} [G] (None at m = 0)."""
        base = cache.base[:, position]  # [G, d]
        if position == 0:
            x = base + self.action_embed.weight[self.start_index]
        elif prev_action is None:
            raise ValueError(f"decoder step {position} needs the previous agent's action")
        else:
            x = base + self.action_embed.weight.index_select(0, prev_action)
        slot = cache.base.shape[1] + position
        step_bias = cache.step_bias[:, position]  # [G, 2K]
        g = x.shape[0]
        for layer, block in enumerate(self.blocks):
            attn = block.attn
            qkv = attn.in_proj(block.norm1(x)).view(g, 3, attn.heads, attn.head_dim)  # [G, 3, h, d/h]
            kv = cache.kv[layer]
            kv[:, :, :, slot] = qkv[:, 1:]
            x = x + attn.attend_one(qkv[:, 0], kv[:, 0], kv[:, 1], step_bias)
            x = x + block.mlp(block.norm2(x))
        return self.norm(x)
