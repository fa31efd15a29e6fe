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
