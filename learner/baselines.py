"""Which learner an ``algorithm`` name builds: SOS-MARL's own or one of the baselines (docs/BASELINES.md).

Every learner has the same face to its runners (``learner.trainer.Trainer``): ``policy``,
``version``, ``update(batch) -> UpdateStats``, ``weights()``, ``state_dict()`` / ``load_state_dict()``.
"""

from __future__ import annotations

from typing import Union

from learner.baseline_config import BaselineConfig
from learner.config import ConfigError, LossConfig
from learner.mappo import MappoLearner
from learner.policy import Policy
from learner.qmix import QmixLearner
from learner.train_config import LearnerConfig
from learner.update import Learner

AnyLearner = Union[Learner, MappoLearner, QmixLearner]

BASELINES = ("mappo", "ippo", "qmix", "vdn")
"""Algorithm names of the baselines (every agent its own group, no probe pool)."""


def make_learner(
    algorithm: str, policy: Policy, learner: LearnerConfig, loss: LossConfig, baselines: BaselineConfig, seed: int = 0
) -> AnyLearner:
    """The learner of ``algorithm`` ("sos", "mappo", "ippo", "qmix" or "vdn") around ``policy``."""
    if algorithm == "sos":
        return Learner(policy, learner, loss, seed=seed)
    if algorithm in ("mappo", "ippo"):
        return MappoLearner(policy, baselines.mappo, seed=seed, centralised=algorithm == "mappo")
    if algorithm in ("qmix", "vdn"):
        cfg = baselines.qmix
        if algorithm == "vdn" and not cfg.vdn:
            cfg = cfg.replace(vdn=True)
        return QmixLearner(policy, cfg, seed=seed)
    raise ConfigError(f"unknown algorithm {algorithm!r}: choose sos, {', '.join(BASELINES)}")
