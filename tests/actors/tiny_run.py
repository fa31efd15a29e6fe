"""The run config of a tiny service run (``--set`` overrides): two workers, a tiny model, one epoch, few evaluations.

Shared by the service's tests under tests/actors (the service, the baselines, the comparison, the local runner).
"""

from __future__ import annotations

from tests.tiny import TINY_MODEL_SETS

TINY = [
    "scenario=close-1b2a-10",
    *TINY_MODEL_SETS,
    "rollout.num_workers=2", "rollout.envs_per_worker=4", "rollout.length=8",
    "learner.epochs=1", "learner.minibatches=1", "learner.scoring_batch=8",
    "probe.request_fraction=0.2", "probe.window=4",
    "limits.checkpoint_every=2", "limits.eval_every=3", "limits.eval_episodes=2",
]
