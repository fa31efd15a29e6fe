"""The tiny SOS-MARL model the command-line and evaluation tests save and load: seconds, not minutes, on two cores."""

from __future__ import annotations

from learner.config import ModelConfig

TINY_MODEL = ModelConfig(embed_dim=16, num_heads=2, env_cnn_channels=(4, 8), box_cnn_channels=(4, 8), mixer_hidden=8,
                         state_dim=16, scoring_hidden=8)
