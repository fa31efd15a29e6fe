"""The moving average of the policy's weights (learner.policy_average) and the Trainer's evaluation weights."""

from __future__ import annotations

import pytest
import torch

from learner.config import ConfigError, GroupingConfig, GroupingMode, LossConfig, ModelConfig
from learner.policy import Policy
from learner.policy_average import PolicyAverage, uniform_average
from learner.train_config import LearnerConfig
from learner.trainer import POLICY_AVERAGE_KEY, Trainer
from learner.update import UpdateStats
from learner.weights_io import policy_from_bytes

TINY = ModelConfig(embed_dim=16, num_heads=2, env_cnn_channels=(4, 8), box_cnn_channels=(4, 8), mixer_hidden=8,
                   state_dim=16, scoring_hidden=8)


def _policy(seed: int) -> Policy:
    torch.manual_seed(seed)
    return Policy(TINY, GroupingConfig(mode=GroupingMode.SINGLE))


def _perturb(policy: Policy, seed: int) -> None:
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for parameter in policy.parameters():
            parameter.add_(torch.randn(parameter.shape, generator=generator))


def test_the_average_follows_the_reference_recursion() -> None:
    policy = _policy(0)
    decay = 0.9
    average = PolicyAverage(policy, decay)
    reference = {k: v.clone() for k, v in policy.state_dict().items()}
    for step in range(5):
        _perturb(policy, step)
        average.update(policy)
        for name, value in policy.state_dict().items():  # written out: w_avg = d w_avg + (1 - d) w
            reference[name] = decay * reference[name] + (1 - decay) * value if value.dtype.is_floating_point else value
    for name, value in average.averaged.state_dict().items():
        torch.testing.assert_close(value, reference[name], rtol=1e-5, atol=1e-6)
    assert not any(p.requires_grad for p in average.averaged.parameters())
    loaded, version = policy_from_bytes(average.weights(7))
    assert version == 7
    for name, value in loaded.state_dict().items():
        torch.testing.assert_close(value, reference[name], rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="decay"):
        PolicyAverage(policy, 1.0)
    with pytest.raises(ConfigError, match="ema_decay"):
        LearnerConfig(ema_decay=1.0)


class _PerturbingLearner:
    """A learner whose update moves every weight by a fixed random step."""

    def __init__(self, policy: Policy) -> None:
        self.policy, self.version, self.updates = policy, 0, 0

    def update(self, batch: object) -> UpdateStats:
        _perturb(self.policy, self.version)
        self.version += 1
        return UpdateStats(self.version, 0, False, 0.0, 4, {})

    def weights(self) -> bytes:
        from learner.weights_io import policy_bytes

        return policy_bytes(self.policy, self.version)

    def state_dict(self) -> dict[str, object]:
        return {"policy": {k: v.clone() for k, v in self.policy.state_dict().items()}, "version": self.version}

    def load_state_dict(self, state: dict[str, object]) -> None:
        self.policy.load_state_dict(state["policy"])  # type: ignore[arg-type]
        self.version = int(state["version"])  # type: ignore[arg-type]


def _first_weight(data: bytes) -> torch.Tensor:
    policy, _ = policy_from_bytes(data)
    return next(iter(policy.parameters())).detach().clone()


def test_the_trainer_evaluates_the_average_acts_with_the_newest_and_checkpoints_both() -> None:
    off = Trainer(_PerturbingLearner(_policy(1)), LearnerConfig(), LossConfig(), label_window=4)  # type: ignore[arg-type]
    off.step(object())
    torch.testing.assert_close(_first_weight(off.eval_weights()), _first_weight(off.weights()))
    assert off.eval_policy() is off.learner.policy
    assert POLICY_AVERAGE_KEY not in off.state_dict()

    trainer = Trainer(_PerturbingLearner(_policy(1)), LearnerConfig(ema_decay=0.5), LossConfig(), label_window=4)  # type: ignore[arg-type]
    start = next(iter(trainer.learner.policy.parameters())).detach().clone()
    for _ in range(3):
        trainer.step(object())
    newest, averaged = _first_weight(trainer.weights()), _first_weight(trainer.eval_weights())
    assert not torch.equal(newest, averaged) and not torch.equal(averaged, start)
    torch.testing.assert_close(next(iter(trainer.eval_policy().parameters())), averaged)
    state = trainer.state_dict()
    assert POLICY_AVERAGE_KEY in state
    resumed = Trainer(_PerturbingLearner(_policy(2)), LearnerConfig(ema_decay=0.5), LossConfig(), label_window=4)  # type: ignore[arg-type]
    resumed.load_state_dict(state)
    torch.testing.assert_close(_first_weight(resumed.eval_weights()), averaged)
    torch.testing.assert_close(_first_weight(resumed.weights()), newest)
    # A checkpoint without the average (the option was off) starts it at the restored weights.
    fresh = Trainer(_PerturbingLearner(_policy(3)), LearnerConfig(ema_decay=0.5), LossConfig(), label_window=4)  # type: ignore[arg-type]
    fresh.load_state_dict(off.state_dict())
    torch.testing.assert_close(_first_weight(fresh.eval_weights()), _first_weight(off.weights()))


def test_the_uniform_average_of_checkpoints_is_the_mean_of_each_weight() -> None:
    policies = [Policy(TINY, GroupingConfig(mode=GroupingMode.SINGLE), seed=s) for s in range(3)]
    states = [p.state_dict() for p in policies]
    average = uniform_average(states)
    for name, value in average.items():
        if value.dtype.is_floating_point:
            expected = (states[0][name] + states[1][name] + states[2][name]) / 3
            torch.testing.assert_close(value, expected, rtol=1e-6, atol=1e-7)
        else:
            assert torch.equal(value, states[-1][name])
    fresh = Policy(TINY, GroupingConfig(mode=GroupingMode.SINGLE), seed=9)
    fresh.load_state_dict(average)  # a policy of the same architecture takes it
    other = Policy(TINY.replace(recurrent=True), GroupingConfig(mode=GroupingMode.SINGLE)).state_dict()
    with pytest.raises(ValueError, match="not of one architecture"):
        uniform_average([states[0], other])
    with pytest.raises(ValueError, match="no weights to average"):
        uniform_average([])
