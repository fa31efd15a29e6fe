"""Every loss and return helper against a slow loop-based reference."""

from __future__ import annotations

import math

import pytest
import torch

from learner.advantages import (
    lambda_returns,
    masked_mean,
    n_step_returns,
    normalise_advantages,
    sequential_advantages,
)
from learner.config import RelatedLoss
from learner.losses import (
    approx_kl,
    aux_state_loss,
    entropy_bonus,
    ppo_clip_loss,
    recursive_decomposition_loss,
    related_loss,
    scoring_losses,
    td_loss,
)


def _rng(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _mask(g: int, k: int, gen: torch.Generator) -> torch.Tensor:
    sizes = torch.randint(1, k + 1, (g,), generator=gen)
    return torch.arange(k)[None, :] < sizes[:, None]


def test_ppo_clip_loss_matches_loop() -> None:
    gen = _rng(0)
    g, k, eps = 9, 4, 0.2
    logp = torch.randn(g, k, generator=gen) * 0.5 - 1.5
    old = logp + torch.randn(g, k, generator=gen) * 0.4
    adv = torch.randn(g, k, generator=gen)
    mask = _mask(g, k, gen)
    total, count = 0.0, 0
    for i in range(g):
        for m in range(k):
            if not mask[i, m]:
                continue
            r = math.exp(float(logp[i, m] - old[i, m]))
            a = float(adv[i, m])
            clipped = min(max(r, 1 - eps), 1 + eps)
            total += min(r * a, clipped * a)
            count += 1
    assert ppo_clip_loss(logp, old, adv, mask, eps).item() == pytest.approx(-total / count, rel=1e-5)


def test_ppo_clip_loss_gradient_only_reaches_the_new_log_prob() -> None:
    logp = torch.tensor([-1.0, -2.0], requires_grad=True)
    old = torch.tensor([-1.0, -2.0], requires_grad=True)
    adv = torch.tensor([1.0, -1.0], requires_grad=True)
    ppo_clip_loss(logp, old, adv, torch.ones(2, dtype=torch.bool), 0.2).backward()
    assert logp.grad is not None and old.grad is None and adv.grad is None
    # At ratio 1 the gradient is -A / count.
    torch.testing.assert_close(logp.grad, torch.tensor([-0.5, 0.5]))


def test_approx_kl_matches_loop_and_is_zero_for_an_unchanged_policy() -> None:
    gen = _rng(7)
    new, old = torch.randn(4, 3, generator=gen) - 1.0, torch.randn(4, 3, generator=gen) - 1.0
    mask = _mask(4, 3, gen)
    values = [math.exp(new[i, m] - old[i, m]) - 1.0 - (new[i, m] - old[i, m]).item()
              for i in range(4) for m in range(3) if mask[i, m]]
    assert approx_kl(new, old, mask).item() == pytest.approx(sum(values) / len(values), rel=1e-5)
    assert approx_kl(old, old, mask).item() == 0.0
    assert min(values) >= 0.0


def test_entropy_bonus_matches_loop() -> None:
    gen = _rng(1)
    logits = torch.randn(5, 3, 5, generator=gen)
    mask = _mask(5, 3, gen)
    values = []
    for i in range(5):
        for m in range(3):
            if mask[i, m]:
                p = torch.softmax(logits[i, m], -1).tolist()
                values.append(-sum(x * math.log(x) for x in p))
    assert entropy_bonus(logits, mask).item() == pytest.approx(sum(values) / len(values), rel=1e-5)


def test_td_loss_matches_loop_and_detaches_target() -> None:
    gen = _rng(2)
    q = torch.randn(6, 3, generator=gen, requires_grad=True)
    target = torch.randn(6, 3, generator=gen, requires_grad=True)
    mask = torch.rand(6, 3, generator=gen) > 0.3
    qd, td = q.detach(), target.detach()
    ref = [(float(td[t, e]) - float(qd[t, e])) ** 2 for t in range(6) for e in range(3) if mask[t, e]]
    loss = td_loss(q, target, mask)
    assert loss.item() == pytest.approx(sum(ref) / len(ref), rel=1e-5)
    loss.backward()
    assert target.grad is None and q.grad is not None
    assert td_loss(q, target).item() == pytest.approx(((target - q) ** 2).mean().item(), rel=1e-6)


def _episode_bounds(term: torch.Tensor, end: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    return term, end | term


def _random_rollout(seed: int, t: int = 12, e: int = 4) -> tuple[torch.Tensor, ...]:
    gen = _rng(seed)
    rewards = torch.randn(t, e, generator=gen)
    next_values = torch.randn(t, e, generator=gen)
    terminated = torch.rand(t, e, generator=gen) < 0.15
    truncated = torch.rand(t, e, generator=gen) < 0.1
    terminated, episode_end = _episode_bounds(terminated, truncated)
    return rewards, next_values, terminated, episode_end


def _reference_n_step(rewards, next_values, terminated, episode_end, gamma: float, n: int) -> torch.Tensor:
    steps, envs = rewards.shape
    out = torch.zeros(steps, envs)
    for e in range(envs):
        for t in range(steps):
            total, disc = 0.0, 1.0
            for i in range(n):
                j = t + i
                total += disc * float(rewards[j, e])
                if i == n - 1 or j == steps - 1 or bool(episode_end[j, e]):
                    if not bool(terminated[j, e]):
                        total += disc * gamma * float(next_values[j, e])
                    break
                disc *= gamma
            out[t, e] = total
    return out


@pytest.mark.parametrize("n", [1, 3, 20])
def test_n_step_returns_match_loop(n: int) -> None:
    batch = _random_rollout(3 + n)
    got = n_step_returns(*batch, gamma=0.9, n=n)
    torch.testing.assert_close(got, _reference_n_step(*batch, 0.9, n), rtol=1e-5, atol=1e-5)


def test_lambda_returns_match_weighted_n_step_returns() -> None:
    # Independent reference: G^lambda_t = (1 - lam) sum_{n<h} lam^(n-1) G^(n)_t + lam^(h-1) G^(h)_t,
    # h = steps from t to the end of its episode or of the rollout.
    rewards, next_values, terminated, episode_end = _random_rollout(7)
    gamma, lam = 0.95, 0.7
    steps, envs = rewards.shape
    n_step = {
        n: _reference_n_step(rewards, next_values, terminated, episode_end, gamma, n) for n in range(1, steps + 1)
    }
    ref = torch.zeros(steps, envs)
    for e in range(envs):
        for t in range(steps):
            h = 1
            while t + h - 1 < steps - 1 and not bool(episode_end[t + h - 1, e]):
                h += 1
            value = sum((1 - lam) * lam ** (n - 1) * float(n_step[n][t, e]) for n in range(1, h))
            ref[t, e] = value + lam ** (h - 1) * float(n_step[h][t, e])
    got = lambda_returns(rewards, next_values, terminated, episode_end, gamma, lam)
    torch.testing.assert_close(got, ref, rtol=1e-5, atol=1e-5)


def test_lambda_returns_limits() -> None:
    batch = _random_rollout(11)
    torch.testing.assert_close(lambda_returns(*batch, gamma=0.9, lam=0.0), n_step_returns(*batch, gamma=0.9, n=1))
    torch.testing.assert_close(
        lambda_returns(*batch, gamma=0.9, lam=1.0), n_step_returns(*batch, gamma=0.9, n=100), rtol=1e-5, atol=1e-5
    )


def test_recursive_decomposition_loss_matches_loop() -> None:
    gen = _rng(4)
    g, k = 7, 4
    q = torch.randn(g, k, generator=gen, requires_grad=True)
    v = torch.randn(g, k, generator=gen, requires_grad=True)
    mask = _mask(g, k, gen)
    terms = []
    for i in range(g):
        size = int(mask[i].sum())
        for m in range(size - 1):
            terms.append((float(q.detach()[i, m]) - float(v.detach()[i, m + 1])) ** 2)
    loss = recursive_decomposition_loss(q, v, mask)
    assert loss.item() == pytest.approx(sum(terms) / len(terms), rel=1e-5)
    loss.backward()
    assert v.grad is None
    # The last member's Q^k gets no gradient from this loss (the TD loss trains it).
    last = mask.sum(1) - 1
    assert torch.all(q.grad[torch.arange(g), last] == 0)


def test_recursive_decomposition_loss_of_singletons_is_zero() -> None:
    mask = torch.tensor([[True], [True]])
    assert recursive_decomposition_loss(torch.ones(2, 1), torch.zeros(2, 1), mask).item() == 0.0


def test_aux_state_loss_matches_loop() -> None:
    gen = _rng(5)
    pred = torch.randn(4, 3, 6, generator=gen)
    target = torch.randn(4, 3, 6, generator=gen)
    mask = _mask(4, 3, gen)
    per_agent = [
        sum((float(pred[i, m, f]) - float(target[i, m, f])) ** 2 for f in range(6))
        for i in range(4)
        for m in range(3)
        if mask[i, m]
    ]
    assert aux_state_loss(pred, target, mask).item() == pytest.approx(sum(per_agent) / len(per_agent), rel=1e-5)


def test_scoring_losses_match_loop() -> None:
    gen = _rng(6)
    sigma, sigma_label = torch.rand(5, 8, generator=gen), torch.rand(5, 8, generator=gen)
    sigma_mask = torch.rand(5, 8, generator=gen) > 0.4
    w, w_label = torch.rand(30, generator=gen), torch.rand(30, generator=gen)
    w_mask = torch.rand(30, generator=gen) > 0.5
    ref_a = [
        (float(sigma[t, b]) - float(sigma_label[t, b])) ** 2 for t in range(5) for b in range(8) if sigma_mask[t, b]
    ]
    ref_r = [(float(w[p]) - float(w_label[p])) ** 2 for p in range(30) if w_mask[p]]
    affect, related = scoring_losses(sigma, sigma_label, sigma_mask, w, w_label, w_mask)
    assert affect.item() == pytest.approx(sum(ref_a) / len(ref_a), rel=1e-5)
    assert related.item() == pytest.approx(sum(ref_r) / len(ref_r), rel=1e-5)


@pytest.mark.parametrize("kind", list(RelatedLoss))
def test_the_related_losses_match_loops(kind: RelatedLoss) -> None:
    gen = _rng(8)
    w = torch.rand(30, generator=gen) * 0.98 + 0.01
    label = torch.where(torch.rand(30, generator=gen) < 0.2, torch.rand(30, generator=gen), torch.zeros(30))
    mask = torch.rand(30, generator=gen) > 0.3
    valid = [p for p in range(30) if mask[p]]
    y, x = {p: float(label[p]) for p in valid}, {p: float(w[p]) for p in valid}
    pos = {p: -y[p] * math.log(x[p]) for p in valid}
    neg = {p: -(1 - y[p]) * math.log(1 - x[p]) for p in valid}
    if kind is RelatedLoss.MSE:
        expected = sum((x[p] - y[p]) ** 2 for p in valid) / len(valid)
    elif kind is RelatedLoss.BCE:
        expected = sum(pos[p] + neg[p] for p in valid) / len(valid)
    else:
        expected = 0.5 * (sum(pos.values()) / sum(y.values()) + sum(neg.values()) / sum(1 - v for v in y.values()))
    assert related_loss(w, label, mask, kind).item() == pytest.approx(expected, rel=1e-5)


def test_the_balanced_related_loss_weighs_the_rare_positives_as_much_as_the_negatives() -> None:
    w = torch.tensor([0.9, 0.2, 0.5])
    both = related_loss(w, torch.tensor([1.0, 0.0, 0.0]), torch.ones(3, dtype=torch.bool), RelatedLoss.BALANCED_BCE)
    assert both.item() == pytest.approx(0.5 * (-math.log(0.9) + 0.5 * (-math.log(0.8) - math.log(0.5))), rel=1e-6)
    # A minibatch without positives: the negative part alone (no 0/0).
    none = related_loss(w, torch.zeros(3), torch.ones(3, dtype=torch.bool), RelatedLoss.BALANCED_BCE)
    assert none.item() == pytest.approx((-math.log(0.1) - math.log(0.8) - math.log(0.5)) / 3, rel=1e-6)
    # One positive among 19 negatives: each class carries half the loss, so the positive's gradient is 10x the
    # plain BCE's (-0.5 / w against -1 / (20 w)) and each negative's 10/19 of it.
    w = torch.full((20,), 0.1, requires_grad=True)
    label = torch.zeros(20)
    label[0] = 1.0
    related_loss(w, label, torch.ones(20, dtype=torch.bool), RelatedLoss.BALANCED_BCE).backward()
    assert w.grad is not None
    assert w.grad[0].item() == pytest.approx(-0.5 / 0.1, rel=1e-5)
    torch.testing.assert_close(w.grad[1:], torch.full((19,), 0.5 / 19 / 0.9))


def test_advantage_helpers_match_loop() -> None:
    gen = _rng(7)
    q = torch.randn(6, 4, generator=gen, requires_grad=True)
    v = torch.randn(6, 4, generator=gen)
    mask = _mask(6, 4, gen)
    adv = sequential_advantages(q, v)
    assert not adv.requires_grad
    torch.testing.assert_close(adv, (q.detach() - v))
    valid = [float(adv[i, m]) for i in range(6) for m in range(4) if mask[i, m]]
    mean = sum(valid) / len(valid)
    std = math.sqrt(sum((x - mean) ** 2 for x in valid) / len(valid))
    norm = normalise_advantages(adv, mask)
    for i in range(6):
        for m in range(4):
            expected = (float(adv[i, m]) - mean) / (std + 1e-8) if mask[i, m] else 0.0
            assert float(norm[i, m]) == pytest.approx(expected, rel=1e-4, abs=1e-5)


def test_masked_mean_of_nothing_is_zero() -> None:
    assert masked_mean(torch.ones(3), torch.zeros(3, dtype=torch.bool)).item() == 0.0
