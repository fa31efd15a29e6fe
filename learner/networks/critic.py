"""Group critic (DESIGN.md 3.1): Q(o_g, a_{1:m-1}, .) in R^A at every decision position m.

A :class:`~learner.networks.decoder.CausalDecoder` of its own and a linear Q
head. From its output Q [G, K, A] and the actor's pi [G, K, A]:

    Q^m = Q(o_g, a_{1:m-1}, a_m)                (:func:`taken_q`)
    V^m = sum_a pi(a | o_g, a_{1:m-1}) Q(o_g, a_{1:m-1}, a)   (:func:`expected_q`)
    Q_g = Q^k, read at the group's last member (:func:`group_q`)

:meth:`GroupCritic.greedy_decode` approximates max over the group's joint
actions of Q_g by greedy sequential decoding (a_m = argmax Q at each position,
with the KV cache), which the TD target uses with the target network.
"""

from __future__ import annotations

import torch
from torch import nn

from learner.config import ModelConfig
from learner.networks.action_mask import mask_logits
from learner.networks.decoder import CausalDecoder
from learner.precision import float32


class GroupCritic(nn.Module):
    """memory f' [G, K, d], mask [G, K], actions [G, K] -> Q [G, K, A]."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.decoder = CausalDecoder(config)
        self.head = nn.Linear(config.embed_dim, config.num_actions)

    def forward(self, memory: torch.Tensor, mask: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Teacher-forced Q(o_g, a_{1:m-1}, .) for every position: [G, K, A]."""
        return float32(self.head, self.decoder(memory, mask, actions))

    def greedy_decode(
        self, memory: torch.Tensor, mask: torch.Tensor, allowed: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Greedy sequential decoding: actions int64 [G, K] (0 where padded) and their Q [G, K, A]; the argmax
        runs over the ``allowed`` actions only (bool [G, K, A], None: all)."""
        cache = self.decoder.start(memory, mask)
        choices: list[torch.Tensor] = []
        step_q: list[torch.Tensor] = []
        prev: torch.Tensor | None = None
        for m in range(memory.shape[1]):
            q = float32(self.head, self.decoder.step(cache, m, prev))  # [G, A]
            prev = mask_logits(q, None if allowed is None else allowed[:, m]).argmax(dim=-1)
            choices.append(prev)
            step_q.append(q)
        return torch.stack(choices, dim=1) * mask, torch.stack(step_q, dim=1)

def taken_q(q_all: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """Q^m [G, K] read at the taken actions from Q [G, K, A] and actions [G, K]."""
    return q_all.gather(-1, actions.long()[..., None])[..., 0]


def expected_q(q_all: torch.Tensor, probs: torch.Tensor) -> torch.Tensor:
    """V^m = sum_a pi(a) Q(., a): [G, K] from Q and pi, both [G, K, A]."""
    return (q_all * probs).sum(-1)


def group_q(per_position: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Value at each group's last valid position: [G, K] values, mask [G, K] -> [G] (Q_g = Q^k)."""
    last = (mask.long().sum(1) - 1).clamp(min=0)  # [G]
    return per_position.gather(1, last[:, None])[:, 0]
