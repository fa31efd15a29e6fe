"""The seed family of evaluation episodes, in a module of its own so that the CLI reads it without torch."""

EVAL_SEED = 2_000_003
"""Default seed of evaluation episodes: training workers seed their copies with seed * 1000 + worker + 1
(well below it for any seed a user picks) and spawn per-copy streams from it, so no evaluation episode
repeats a training one."""
