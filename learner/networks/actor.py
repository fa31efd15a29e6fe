"""Sequential actor (DESIGN.md 3.1): position m outputs pi(a_m | o_g, a_{1:m-1}).

A :class:`~learner.networks.decoder.CausalDecoder` and a linear policy head.
Training: :meth:`SequentialActor.forward` gives the logits of every position
in one teacher-forced pass. Acting: :meth:`SequentialActor.act` decodes the K
positions of all G groups in lockstep with a KV cache, greedy or sampled;
padded positions get action 0 and log-probability 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from learner.config import ModelConfig
from learner.networks.action_mask import collision_free, mask_logits
from learner.networks.decoder import CausalDecoder
from learner.precision import float32


@dataclass(frozen=True)
class ActorOutput:
    """Result of autoregressive acting for G groups of up to K agents."""

    actions: torch.Tensor
    """int64 [G, K]: a_m (0 where padded)."""
    log_prob: torch.Tensor
    """float [G, K]: log pi(a_m | o_g, a_{1:m-1}) (0 where padded)."""
    logits: torch.Tensor
    """float [G, K, A]: the logits a_m was drawn from."""


class SequentialActor(nn.Module):
    """Causal decoder + policy head over the A actions."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.decoder = CausalDecoder(config)
        self.head = nn.Linear(config.embed_dim, config.num_actions)

    def forward(
        self, memory: torch.Tensor, mask: torch.Tensor, actions: torch.Tensor, allowed: torch.Tensor | None = None,
        positions: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Teacher-forced logits [G, K, A] from memory [G, K, d], mask [G, K], actions [G, K]; ``allowed``
        bool [G, K, A] masks unavailable actions (None: all available); with ``positions`` int [G, K, 2] a move
        that collides with an earlier member's taken move is masked too (``collision_free``)."""
        if positions is not None:
            free = collision_free(positions, actions, mask)
            allowed = free if allowed is None else allowed & free
        return mask_logits(float32(self.head, self.decoder(memory, mask, actions)), allowed)

    def act(
        self,
        memory: torch.Tensor,
        mask: torch.Tensor,
        *,
        greedy: bool,
        generator: torch.Generator | None = None,
        allowed: torch.Tensor | None = None,
        positions: torch.Tensor | None = None,
    ) -> ActorOutput:
        """Decode K positions of memory [G, K, d] autoregressively (KV cache: O(K) attention per step);
        ``allowed`` bool [G, K, A] masks unavailable actions (None: all available); with ``positions`` int
        [G, K, 2] each position's moves that collide with its predecessors' chosen moves are masked as well."""
        cache = self.decoder.start(memory, mask)
        # Gumbel-max sampling: argmax(logits + Gumbel noise) is a draw from softmax(logits);
        # the noise of all K steps is drawn up front, so a step adds two ops, not six.
        noise = None if greedy else gumbel_noise((*mask.shape, self.head.out_features), generator, memory.float())
        choices: list[torch.Tensor] = []
        step_logits: list[torch.Tensor] = []
        prev: torch.Tensor | None = None
        # [G, K]: the choices so far, stay until chosen (only the collision mask reads them)
        so_far = None if positions is None else torch.zeros(mask.shape, dtype=torch.long, device=memory.device)
        for m in range(memory.shape[1]):
            allowed_m = None if allowed is None else allowed[:, m]
            if positions is not None and so_far is not None and m > 0:
                free = collision_free(positions, so_far, mask, at=m)  # [G, A]
                allowed_m = free if allowed_m is None else allowed_m & free
            logits = mask_logits(float32(self.head, self.decoder.step(cache, m, prev)), allowed_m)
            prev = logits.argmax(dim=-1) if noise is None else (logits + noise[:, m]).argmax(dim=-1)
            # A padded position's draw feeds only later padded positions; it is zeroed below.
            choices.append(prev)
            if so_far is not None:
                so_far[:, m] = prev * mask[:, m]
            step_logits.append(logits)
        logits_all = torch.stack(step_logits, dim=1)  # [G, K, A]
        actions = torch.stack(choices, dim=1) * mask  # [G, K]
        log_prob = action_log_prob(logits_all, actions) * mask
        return ActorOutput(actions=actions, log_prob=log_prob, logits=logits_all)


def gumbel_noise(shape: tuple[int, ...], generator: torch.Generator | None, like: torch.Tensor) -> torch.Tensor:
    """Standard Gumbel noise -log(-log U) of ``shape`` on like's device and dtype."""
    u = torch.rand(shape, generator=generator, device=like.device, dtype=like.dtype)
    return -torch.log(-torch.log(u.clamp_(min=torch.finfo(like.dtype).tiny)))


def action_log_prob(logits: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """log pi(a_m) [G, K] from logits [G, K, A] and actions [G, K]."""
    return torch.log_softmax(logits, dim=-1).gather(-1, actions.long()[..., None])[..., 0]
