"""bfloat16 autocast against float32: the same losses and gradients within stated tolerances.

The tolerances are those docs/PERFORMANCE.md states: under bf16 the learner's outputs (Q_tot, logits,
values) stay within 1% of their scale (at least 1) of their fp32 values, the gradient of a loss keeps a
cosine similarity above 0.995 with its fp32 gradient and its norm within 2% (measured: 0.6% and
0.99998 on the test model). These run on any CPU (bf16 is emulated where the
CPU lacks it: slow, but the same numbers).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from learner.config import GroupingConfig, GroupingMode, ModelConfig
from learner.networks.attention import explicit_attention
from learner.policy import Policy
from learner.precision import Precision, autocast, float32, native_bf16, resolve
from learner.rows import StateRows, forward
from tests.learner.world_batches import WorldRollout

MODEL = ModelConfig(embed_dim=32, num_heads=2, env_cnn_channels=(8, 16), box_cnn_channels=(8, 16), mixer_hidden=16, state_dim=16, scoring_hidden=8)


def test_auto_resolves_from_the_cpu_flags() -> None:
    cpu = torch.device("cpu")
    assert resolve(Precision.AUTO, cpu) is (Precision.BF16 if native_bf16(cpu) else Precision.FP32)
    assert resolve(Precision.FP32, cpu) is Precision.FP32 and resolve(Precision.BF16, cpu) is Precision.BF16
    assert not native_bf16(torch.device("meta"))


def test_float32_heads_stay_float32_under_autocast() -> None:
    head = torch.nn.Linear(8, 3)
    x = torch.randn(4, 8)
    with autocast(Precision.BF16, x.device):
        assert head(x).dtype == torch.bfloat16
        out = float32(head, x.bfloat16())
    assert out.dtype == torch.float32
    torch.testing.assert_close(out, head(x.bfloat16().float()))


@pytest.mark.parametrize("causal", [False, True])
def test_explicit_attention_equals_sdpa(causal: bool) -> None:
    g = torch.Generator().manual_seed(0)
    q, k, v = (torch.randn(5, 2, 4, 8, generator=g) for _ in range(3))
    keys = torch.tensor([[True] * 4, [True, True, False, False], [True, False, False, False],
                         [True, True, True, False], [True] * 4])
    mask = None if causal else keys[:, None, None, :]
    expected = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, is_causal=causal)
    torch.testing.assert_close(explicit_attention(q, k, v, mask, causal), expected, atol=1e-6, rtol=1e-5)


def _outputs(policy: Policy, data: StateRows, precision: Precision) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
    rows = np.arange(data.grid.shape[0])  # every state row, the final one included
    actions = data.last_action[torch.from_numpy(rows)].reshape(-1)
    policy.zero_grad(set_to_none=True)
    fwd = forward(policy, data, rows, actions, critic_trains_encoder=True, precision=precision)
    out = {"q_tot": fwd.q_tot, "logits": fwd.logits[fwd.mask], "value": fwd.value[fwd.mask],
           "q_taken": fwd.q_taken[fwd.mask]}
    loss = (fwd.q_tot ** 2).mean() + torch.log_softmax(fwd.logits, -1)[fwd.mask].mean() + fwd.value[fwd.mask].pow(2).mean()
    loss.backward()
    grad = torch.cat([p.grad.reshape(-1) for p in policy.parameters() if p.grad is not None])
    return {name: t.detach() for name, t in out.items()}, grad


@pytest.mark.parametrize("mode", [GroupingMode.SINGLE, GroupingMode.RANDOM])
def test_bf16_outputs_and_gradients_match_fp32(mode: GroupingMode) -> None:
    grouping = GroupingConfig(mode=mode)
    policy = Policy(MODEL, grouping, seed=0)
    batch = WorldRollout(MODEL, grouping, n_envs=4, steps=8, seed=2).next_batch()
    data = StateRows.of(batch, prepare=policy.prepare)
    ref, ref_grad = _outputs(policy, data, Precision.FP32)
    low, low_grad = _outputs(policy, data, Precision.BF16)
    for name, value in ref.items():
        scale = max(1.0, float(value.abs().max()))
        assert float((low[name] - value).abs().max()) <= 0.01 * scale, name
    cosine = F.cosine_similarity(low_grad, ref_grad, dim=0)
    assert cosine > 0.995
    assert abs(float(low_grad.norm() / ref_grad.norm()) - 1.0) < 0.02
