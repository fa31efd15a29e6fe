"""The critic's Q_tot must see the joint action (docs/LEARNING.md, "The critic was blind to the joint action").

On a tiny close map the two agents start right below a box. A lone push leaves every entity in place,
exactly like ``stay``, and costs -0.5: so Q_tot(push, stay) - Q_tot(stay, stay) = -0.5 exactly. Critic-only
updates on random play move the gap there with the default learner (the VDN anchor of the group values,
TD reaching the encoders, the critic replay). The gap of one learner jumps between evaluations (measured for
the policy seeds 0, 1, 2 every 15 updates: seed 0 -0.01, -0.02, +0.02, -0.49, -0.07, -0.41), so the tests read
its mean over updates 60, 75 and 90: -0.32, -0.32 and -0.33 for those seeds. Without them (the old settings)
the mixer's state-only terms fit most of the return and the gap moves less than half as far (-0.12, -0.16,
-0.09): the second test pins the difference down, so that the first one can fail. (Before the initial weights
were a function of the policy's seed alone, a single evaluation at update 45 read -0.28 against -0.02; on the
new weights it read +0.02 against -0.05: one evaluation was luck of the draw.)
"""

from __future__ import annotations

import pytest


import numpy as np
import torch

from env_server.scenarios import scenario_from_ascii
from learner.config import GroupingConfig, GroupingMode, LossConfig, ModelConfig
from learner.policy import Policy
from learner.train_config import LearnerConfig
from learner.precision import Precision
from learner.rows import StateRows, forward
from learner.update import Learner
from tests.learner.world_batches import WorldRollout

TINY_CLOSE = """
########
#..G...#
#......#
#..BB..#
#..BB..#
#..AA..#
#......#
########
"""
MODEL = ModelConfig(embed_dim=32, num_heads=2, env_cnn_channels=(8, 16), box_cnn_channels=(4, 8), mixer_hidden=16,
                    state_dim=32, scoring_hidden=8)
GROUPING = GroupingConfig(mode=GroupingMode.SINGLE)
UP, STAY = 1, 0


def _push_gap(learner: Learner, batch) -> float:
    """Mean over both agents of Q_tot(lone push up) - Q_tot(stay, stay) at the start state (row 0, copy 0)."""
    data = StateRows.of(batch, prepare=learner.policy.prepare)
    rows = np.array([0])
    learner.policy.eval()
    with torch.no_grad():
        def q_tot(a0: int, a1: int) -> float:
            return float(forward(learner.policy, data, rows, torch.tensor([a0, a1]), True).q_tot[0])

        stay = q_tot(STAY, STAY)
        gap = 0.5 * ((q_tot(UP, STAY) - stay) + (q_tot(STAY, UP) - stay))
    learner.policy.train()
    return gap


def _train_critic(loss: LossConfig, learner_config: LearnerConfig) -> float:
    """The mean push gap over updates 60, 75 and 90 of critic-only training on random-ish play."""
    torch.manual_seed(0)
    scenario = scenario_from_ascii(TINY_CLOSE, "close", 12)
    world = WorldRollout(MODEL, GROUPING, scenario, n_envs=32, steps=16, seed=5)
    learner = Learner(Policy(MODEL, GROUPING, seed=0), learner_config, loss, seed=0)
    fresh = WorldRollout(MODEL, GROUPING, scenario, n_envs=1, steps=1, seed=9).next_batch()  # row 0: the start
    gaps = []
    for update in range(1, UPDATES + 1):  # critic-only updates: the actor's logits are not trained (warm-up)
        world.set_weights(learner.weights())
        learner.update(world.next_batch())
        if update in READ_AT:
            gaps.append(_push_gap(learner, fresh))
    return float(np.mean(gaps))


WARM = LearnerConfig(actor_warmup_updates=1000, precision=Precision.FP32)  # the default learner, critic-only (the actor is not trained)
UPDATES = 90
READ_AT = (60, 75, 90)


@pytest.fixture(scope="module")
def default_gap() -> float:
    return _train_critic(LossConfig(), WARM)


@pytest.mark.slow
def test_critic_learns_that_a_lone_push_is_worse_than_stay(default_gap: float) -> None:
    assert -0.8 < default_gap < -0.2, default_gap


@pytest.mark.slow
def test_without_the_anchor_encoder_gradients_and_replay_the_critic_sees_far_less(default_gap: float) -> None:
    blind = WARM.replace(critic_trains_encoder=False, replay_batches=0, replay_steps=0)
    gap = _train_critic(LossConfig(anchor_coef=0.0), blind)
    assert gap > default_gap + 0.1, (gap, default_gap)
