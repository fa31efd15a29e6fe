"""The memories of an agent's token: ``ModelConfig.recurrent`` (a GRU over the agent's codes whose output joins
its token), ``ModelConfig.frame_stack`` (its previous codes, stacked) and ``ModelConfig.last_action``.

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

from env_server.constants import NUM_ACTIONS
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


class CodeStack(nn.Module):
    """Frame stacking on the codes (``ModelConfig.frame_stack`` k): codes f_t [B, d] and the state
    [B, (k - 1) d] = [f_{t-1}, ..., f_{t-k+1}] -> tokens f_t + g * W [state] [B, d] and the next state
    [f_t, ..., f_{t-k+2}]. Gated from zero as the GRU memory, so that the policy starts as the memoryless one."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        if config.frame_stack < 2:
            raise ValueError(f"CodeStack needs model.frame_stack >= 2, got {config.frame_stack}")
        d = config.embed_dim
        self.proj = nn.Linear((config.frame_stack - 1) * d, d)
        self.gate = nn.Parameter(torch.zeros(d))

    @property
    def hidden_size(self) -> int:
        return self.proj.in_features

    def forward(self, codes: torch.Tensor, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        state = state.to(codes.dtype)
        tokens = codes + self.gate.to(codes.dtype) * self.proj(state)
        d = codes.shape[-1]
        return tokens, torch.cat([codes, state[:, : self.hidden_size - d]], dim=-1)  # the oldest code drops out


class LastActionInput(nn.Module):
    """An agent's previous action as a one-hot [B, A] (all zero: none, an episode's first step) -> its
    embedding [B, d], added to the agent's code (``ModelConfig.last_action``). Zero-initialised, as the memory's
    gate, so that the policy starts as the one without it."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.embed = nn.Linear(NUM_ACTIONS, config.embed_dim, bias=False)
        nn.init.zeros_(self.embed.weight)

    @property
    def width(self) -> int:
        return self.embed.in_features

    def forward(self, previous: torch.Tensor) -> torch.Tensor:
        if previous.shape[-1] != self.width:
            raise ValueError(f"model.last_action needs the previous action's one-hot of width {self.width} after "
                             f"the memory's state, got {previous.shape[-1]} columns")
        return self.embed(previous.to(self.embed.weight.dtype))

    def remember(self, hidden: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """hidden [B, H] ending in the previous-action columns, the actions decided int64 [B] -> hidden with
        their one-hot there."""
        one_hot = nn.functional.one_hot(actions, self.width).to(hidden.dtype)  # [B, A]
        return torch.cat([hidden[:, :-self.width], one_hot], dim=-1)
