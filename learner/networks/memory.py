"""The recurrent memory of ``ModelConfig.recurrent``: a GRU over an agent's codes whose output joins its token.

token_t = f_t + g * h_t, h_t = GRU(f_t, h_{t-1}), with a per-dimension gate g that starts at zero: an untrained
GRU's output (tanh-bounded, of the size of the LayerNorm'd codes) would otherwise perturb every token from the
first update and slow the early learning of the memoryless features (a first run without the gate reached level 3
of the ``close-2b4a-14`` curriculum after 612 updates, the memoryless recipe after 395). With g = 0 the policy
starts as the memoryless one; g's gradient (h_t times the token's) is not zero, so the memory comes in as it
helps (ReZero, Bachlechner et al. 2020, on a residual branch).
"""

from __future__ import annotations

import torch
from torch import nn

from learner.config import ModelConfig


class RecurrentMemory(nn.Module):
    """codes f_t [B, d], state h_{t-1} [B, d] -> tokens f_t + g * h_t [B, d] and h_t [B, d]."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.gru = nn.GRUCell(config.embed_dim, config.embed_dim)
        self.gate = nn.Parameter(torch.zeros(config.embed_dim))

    @property
    def hidden_size(self) -> int:
        return self.gru.hidden_size

    def forward(self, codes: torch.Tensor, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        new_state = self.gru(codes, state.to(codes.dtype))
        return codes + self.gate.to(codes.dtype) * new_state, new_state
