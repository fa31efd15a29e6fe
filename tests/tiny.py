"""The tiny SOS-MARL model the command-line and evaluation tests save and load: seconds, not minutes, on two cores."""

from __future__ import annotations

from learner.config import ModelConfig

TINY_MODEL = ModelConfig(embed_dim=16, num_heads=2, env_cnn_channels=(4, 8), box_cnn_channels=(4, 8), mixer_hidden=8,
                         state_dim=16, scoring_hidden=8)

TINY_MODEL_SETS = [
    "model.embed_dim=16", "model.num_heads=2", "model.env_cnn_channels=[4, 8]", "model.box_cnn_channels=[4, 8]",
    "model.state_dim=16", "model.mixer_hidden=8", "model.scoring_hidden=8",
]
"""The same tiny model as ``--set`` overrides of a run config (the service, rollout and sweep tests)."""


def always_up_policy(mode: str = "single"):  # -> learner.policy.Policy (imported lazily: torch)
    """A tiny policy whose actor always picks "up" (its head's bias; "index" order): its play is known by hand."""
    import torch

    from env_server.constants import NUM_ACTIONS
    from learner.config import GroupingConfig, GroupingMode
    from learner.policy import Policy

    torch.manual_seed(0)
    policy = Policy(TINY_MODEL, GroupingConfig(mode=GroupingMode(mode), order="index"), seed=0)
    with torch.no_grad():
        policy.actor.head.weight.zero_()
        bias = torch.full((NUM_ACTIONS,), -50.0)
        bias[1] = 50.0  # action 1: up
        policy.actor.head.bias.copy_(bias)
    return policy
