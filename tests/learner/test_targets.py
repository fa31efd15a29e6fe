"""The shared target pass equals the separate greedy passes it replaces (``learner.targets``)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from learner.config import GroupingConfig, GroupingMode, ModelConfig
from learner.policy import Policy
from learner.rows import StateRows
from learner.targets import TargetRequest, greedy_next_q_tot, shared_target_pass
from tests.learner.world_batches import WorldRollout

MODEL = ModelConfig(embed_dim=16, num_heads=2, env_cnn_channels=(4, 8), box_cnn_channels=(4, 8), mixer_hidden=8, state_dim=16, scoring_hidden=8)


def _batches(mode: GroupingMode) -> tuple[Policy, list[StateRows]]:
    grouping = GroupingConfig(mode=mode)
    policy = Policy(MODEL, grouping, seed=0)
    out = []
    for seed, (n_envs, steps) in enumerate([(3, 6), (2, 4), (4, 5)]):
        world = WorldRollout(MODEL, grouping, n_envs=n_envs, steps=steps, seed=seed + 1)
        out.append(StateRows.of(world.next_batch(), prepare=policy.prepare))
    return policy, out


@pytest.mark.parametrize("mode", [GroupingMode.SINGLE, GroupingMode.RANDOM, GroupingMode.NONE])
@pytest.mark.parametrize("double", [False, True])
def test_one_shared_pass_equals_a_pass_per_batch(mode: GroupingMode, double: bool) -> None:
    target, batches = _batches(mode)
    online = None
    if double:
        online = Policy(MODEL, GroupingConfig(mode=mode), seed=5)
    rng = np.random.default_rng(0)
    # Rows in any order, with repeats: a replay minibatch's next rows, the fresh batch's t >= 1 rows.
    requests = [TargetRequest(data, rng.integers(0, data.grid.shape[0], size=7)) for data in batches]
    requests.append(TargetRequest(batches[0], np.arange(batches[0].grid.shape[0])))
    shared = shared_target_pass(target, requests, online)
    assert [q.shape for q in shared] == [(len(r.rows),) for r in requests]
    for request, q in zip(requests, shared):
        separate = greedy_next_q_tot(target, request.data, request.rows, online)
        torch.testing.assert_close(q, separate, atol=1e-5, rtol=1e-5)


def test_the_shared_pass_needs_gradients_nowhere() -> None:
    target, batches = _batches(GroupingMode.SINGLE)
    (q,) = shared_target_pass(target, [TargetRequest(batches[0], np.arange(4))])
    assert not q.requires_grad and q.dtype == torch.float32
