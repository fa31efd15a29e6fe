"""The seed family of evaluation episodes, in a module of its own so that the CLI reads it without torch."""

EVAL_SEED = 2_000_003
"""Default seed of evaluation episodes. Training workers seed their copies from 63-bit named streams of the
run's seed (``common.seeds``, ``Stream.ROLLOUT``), so no evaluation episode repeats a training one."""

ABSOLUTE_EVAL_SEED = EVAL_SEED - 1
"""Seed of the absolute metric's re-evaluation of a run's best policy (``actors.comparison.absolute_metric``):
below the periodic evaluations' EVAL_SEED + updates, so it never replays the evaluation that picked it."""
