"""The records :class:`learner.policy.Policy` returns: one joint decision, and a teacher-forced group pass."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from learner.grouping import GroupAssignment

__all__ = ["GroupEvaluation", "PolicyOutput"]


@dataclass(frozen=True)
class PolicyOutput:
    """One joint decision for E copies x N agents."""

    actions: np.ndarray
    """int64 [E, N]: the joint action."""
    log_prob: np.ndarray
    """float32 [E, N]: log pi(a_m | o_g, a_{1:m-1}) of each agent's action."""
    groups: GroupAssignment
    """The groups, decision order and sigma of this step."""
    values: np.ndarray | None
    """float32 [E, N]: V^m of each agent (None unless asked for)."""
    q_taken: np.ndarray | None
    """float32 [E, N]: Q^m of each agent's action (None unless asked for)."""
    hidden: np.ndarray
    """float32 [E, N, H]: the affect GRU's state, the previous groups (``grouping.keep_margin``) and the recurrent
    state (``Policy.hidden_size``) to pass to the next call (zero it where an episode restarts)."""


@dataclass(frozen=True)
class GroupEvaluation:
    """Teacher-forced outputs for G groups of up to K agents (training)."""

    codes: torch.Tensor
    """[B, d]: observation codes f of the flat agent batch."""
    encoded: torch.Tensor
    """[G, K, d]: group encodings f'."""
    logits: torch.Tensor
    """[G, K, A]: actor logits of pi(. | o_g, a_{1:m-1})."""
    q: torch.Tensor
    """[G, K, A]: critic Q(o_g, a_{1:m-1}, .)."""
    aux: torch.Tensor
    """[G, K, AUX_STATE_DIM]: reconstructed state features (eq. 1)."""
    value: torch.Tensor
    """[G, K]: the value head's V(o_g)_m, the state value of the team return seen from agent m's encoding
    (the baseline of the return-based advantage, as MAT reads it off its encoder)."""
    allowed: torch.Tensor | None
    """bool [G, K, A]: the available actions (``ModelConfig.mask_wall_moves``), None when every action is."""
