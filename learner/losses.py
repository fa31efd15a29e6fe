"""SOS-MARL losses (DESIGN.md 3.4) as pure functions of tensors; each returns a scalar to minimise.

Shapes: per-agent terms come in group layout [G, K] with a bool mask (True =
a real agent) or flattened [B]; the TD loss is time-major [T, E]. Every mean
is over the valid entries only (paper eq. 2's 1/(Tn)).
"""

from __future__ import annotations

import torch

from learner.advantages import masked_mean
from learner.config import RelatedLoss


def ppo_clip_loss(
    log_prob: torch.Tensor,
    old_log_prob: torch.Tensor,
    advantages: torch.Tensor,
    mask: torch.Tensor,
    clip_eps: float,
) -> torch.Tensor:
    """Paper eq. 2 with the per-agent ratio r^m = pi(a_m | o, a_{1:m-1}) / pi_old(a_m | o, a_{1:m-1}):

    L = -mean_valid min(r^m A^m, clip(r^m, 1 - eps, 1 + eps) A^m), A^m detached.
    """
    ratio = torch.exp(log_prob - old_log_prob.detach())
    adv = advantages.detach()
    surrogate = torch.minimum(ratio * adv, ratio.clamp(1.0 - clip_eps, 1.0 + clip_eps) * adv)
    return -masked_mean(surrogate, mask)


@torch.no_grad()
def approx_kl(log_prob: torch.Tensor, old_log_prob: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """KL(pi_old || pi) of the taken actions, estimated without bias and never negative (Schulman's k3):
    mean_valid (r - 1) - log r with r = pi / pi_old; a diagnostic of how far an update moved the policy."""
    log_ratio = log_prob - old_log_prob
    return masked_mean(torch.expm1(log_ratio) - log_ratio, mask)


def entropy_bonus(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean policy entropy -sum_a pi log pi over valid positions: logits [..., A], mask [...].

    A bonus: the actor minimises ``ppo_clip_loss - entropy_coef * entropy_bonus``.
    """
    log_p = torch.log_softmax(logits, dim=-1)
    entropy = -(log_p.exp() * log_p).sum(-1)
    return masked_mean(entropy, mask)


def td_loss(q_tot: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Paper eq. 3: mean (G - Q_tot)^2 with the target G detached; q_tot, target [T, E], mask [T, E]."""
    error = (target.detach() - q_tot) ** 2
    return error.mean() if mask is None else masked_mean(error, mask)


def value_loss(values: torch.Tensor, targets: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """MSE of the value head V [G, K] against its return targets [G, K] (GAE + V_old), valid agents only."""
    return masked_mean((values - targets.detach()) ** 2, mask)


def anchor_loss(q_group: torch.Tensor, group_env: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """VDN-style level anchor of the group values: mean over states b of (sum_{g in b} Q_g - G_b)^2.

    q_group [G], group_env int64 [G] (the state row of each group, 0..Bs-1), target [Bs]. The mixer's
    state-only terms can fit the return while its weight on Q_g shrinks, leaving Q_g (and so every
    Q^m) blind to the joint action (docs/LEARNING.md); this loss makes the groups' values themselves
    carry the team return, so the joint action must explain it.
    """
    total = torch.zeros_like(target, dtype=q_group.dtype).index_add(0, group_env, q_group)
    return ((total - target.detach()) ** 2).mean()


def recursive_decomposition_loss(q_taken: torch.Tensor, values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Q^m(o, a_{1:m}) -> V^{m+1}(o, a_{1:m}) for m < k (DESIGN.md 3.1).

    q_taken [G, K] = Q^m, values [G, K] = V^m (detached here), mask [G, K]:
    mean over the pairs (m, m+1) of one group's valid positions of
    (Q^m - V^{m+1})^2. The last member's Q^k = Q_g is trained by the TD loss
    through the mixer instead.
    """
    pair_mask = mask[:, 1:] & mask[:, :-1]  # [G, K-1]
    error = (q_taken[:, :-1] - values[:, 1:].detach()) ** 2
    return masked_mean(error, pair_mask)


def aux_state_loss(predicted: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Paper eq. 1: squared error of the reconstructed state s'_i vs s_i, summed over features,

    averaged over valid agents; predicted, target [G, K, F], mask [G, K].
    """
    error = ((predicted - target.detach()) ** 2).sum(-1)
    return masked_mean(error, mask)


def related_loss(w: torch.Tensor, label: torch.Tensor, mask: torch.Tensor, kind: RelatedLoss = RelatedLoss.MSE,
                 eps: float = 1e-6) -> torch.Tensor:
    """The related score's loss: w [P] in (0, 1) against soft labels [P] in [0, 1] on the valid pairs ``mask``
    [P]. MSE; BCE -[y log w + (1 - y) log(1 - w)] averaged; balanced BCE: the positive part
    -sum(y log w) / sum(y) and the negative part -sum((1 - y) log(1 - w)) / sum(1 - y), half each (a part
    without label mass is left out)."""
    label = label.detach()
    if kind is RelatedLoss.MSE:
        return masked_mean((w - label) ** 2, mask)
    w = w.clamp(eps, 1.0 - eps)
    positive, negative = -label * torch.log(w), -(1.0 - label) * torch.log1p(-w)  # [P] each
    if kind is RelatedLoss.BCE:
        return masked_mean(positive + negative, mask)
    m = mask.to(w.dtype)
    pos_mass, neg_mass = (label * m).sum(), ((1.0 - label) * m).sum()
    parts = [(positive * m).sum() / pos_mass.clamp(min=eps) * (pos_mass > 0),
             (negative * m).sum() / neg_mass.clamp(min=eps) * (neg_mass > 0)]
    present = (pos_mass > 0).to(w.dtype) + (neg_mass > 0).to(w.dtype)
    return (parts[0] + parts[1]) / present.clamp(min=1.0)


def scoring_losses(
    sigma: torch.Tensor,
    sigma_label: torch.Tensor,
    sigma_mask: torch.Tensor,
    w: torch.Tensor,
    w_label: torch.Tensor,
    w_mask: torch.Tensor,
    related: RelatedLoss = RelatedLoss.MSE,
) -> tuple[torch.Tensor, torch.Tensor]:
    """MSE of the affect score (sigma [...] vs labels, mask) and :func:`related_loss` of the related score (w [P]
    vs labels, mask)."""
    affect = masked_mean((sigma - sigma_label.detach()) ** 2, sigma_mask)
    return affect, related_loss(w, w_label, w_mask, related)
