"""Scoring networks (DESIGN.md 3.1): affect AS -> sigma_i in [0, 1], related RS -> w_ij in [0, 1].

AS is a GRU over an agent's recent observation codes f_i (one step per env
step while acting, the hidden state carried by the caller) and an MLP on its
hidden state. RS scores a candidate pair from both agents' codes and
histories and their relative position; it is symmetric by construction
(w_ij = w_ji exactly): the pair enters only through u_i + u_j, u_i * u_j
and |pos_i - pos_j|. Both take detached codes: their losses train them
without reshaping the policy's encoder.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from learner.config import ModelConfig


class AffectScorer(nn.Module):
    """GRU over codes + MLP head: sigma_i = AS(o_i history)."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        hidden = config.scoring_hidden
        self.hidden_size = hidden
        self.gru = nn.GRUCell(config.embed_dim, hidden)
        self.head = nn.Sequential(nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, 1))

    def initial_hidden(self, batch: int, device: torch.device | None = None) -> torch.Tensor:
        """Zero GRU state [B, H] at the start of an episode."""
        return torch.zeros(batch, self.hidden_size, device=device)

    def score(self, hidden: torch.Tensor) -> torch.Tensor:
        """sigma [...] in [0, 1] from GRU states [..., H]."""
        return torch.sigmoid(self.head(hidden))[..., 0]

    def step(self, codes: torch.Tensor, hidden: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One env step: codes [B, d], hidden [B, H] -> sigma [B], new hidden [B, H]."""
        new_hidden = self.gru(codes, hidden)
        return self.score(new_hidden), new_hidden

    def forward_sequence(
        self,
        codes: torch.Tensor,
        hidden0: torch.Tensor,
        reset: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Training over a trajectory chunk.

        codes [T, B, d], hidden0 [B, H], reset bool [T, B] (True: an episode
        starts at t, the hidden state is zeroed before step t) -> sigma [T, B]
        and the hidden states after each step [T, B, H].
        """
        hidden = hidden0
        states = []
        for t in range(codes.shape[0]):
            hidden = hidden * (~reset[t]).to(hidden.dtype)[:, None]
            hidden = self.gru(codes[t], hidden)
            states.append(hidden)
        stacked = torch.stack(states)
        return self.score(stacked), stacked


class RelatedScorer(nn.Module):
    """w_ij = RS(o_i, o_j) for candidate pairs, symmetric in (i, j)."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        hidden = config.scoring_hidden
        self.embed = nn.Sequential(nn.Linear(config.embed_dim + hidden, hidden), nn.ReLU())
        self.head = nn.Sequential(nn.Linear(2 * hidden + 3, hidden), nn.ReLU(), nn.Linear(hidden, 1))
        if config.related_prior is not None:  # w = prior for every pair until the labels move it
            last = self.head[-1]
            nn.init.zeros_(last.weight)
            nn.init.constant_(last.bias, math.log(config.related_prior / (1.0 - config.related_prior)))

    def agent_features(self, codes: torch.Tensor, hidden: torch.Tensor) -> torch.Tensor:
        """u_i [B, Hs] from codes [B, d] and affect GRU states [B, Hs]."""
        return self.embed(torch.cat([codes, hidden], dim=-1))

    def forward(
        self,
        features: torch.Tensor,
        positions: torch.Tensor,
        pairs: torch.Tensor,
        distance_scale: float,
    ) -> torch.Tensor:
        """features u [B, Hs], positions [B, 2], pairs int64 [P, 2] flat ids -> w [P] in [0, 1]."""
        u = features[pairs]  # [P, 2, Hs]
        u_i, u_j = u[:, 0], u[:, 1]
        pos = positions[pairs].to(u.dtype)  # [P, 2, 2]
        delta = (pos[:, 0] - pos[:, 1]).abs() / distance_scale  # [P, 2], symmetric
        x = torch.cat([u_i + u_j, u_i * u_j, delta, delta.norm(dim=-1, keepdim=True)], dim=-1)
        return torch.sigmoid(self.head(x))[:, 0]
