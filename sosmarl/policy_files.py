"""A trained policy from any file a run leaves: a policy file, a run directory or a learner checkpoint.

Shared by ``render``, ``eval``, ``serve-policy``, ``train --gif`` and the dashboard's episode; the errors are
the command line's own (``UserError``: one line, exit status 2).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from sosmarl.errors import UserError

if TYPE_CHECKING:
    from learner.policy import Policy as SosPolicy


def load_policy(path: Path) -> SosPolicy:
    """A trained policy from a weights file, a run directory (its ``policy.safetensors``, else its newest
    checkpoint: a run still in progress) or a learner checkpoint ``RUN_DIR/checkpoints/ckpt_*.pt``."""
    from learner.checkpoint import latest_checkpoint
    from learner.config import ConfigError
    from learner.weights_io import load_policy as load_weights_file

    if path.is_dir():
        weights = path / "policy.safetensors"
        if not weights.is_file():
            newest = latest_checkpoint(path / "checkpoints")
            if newest is None:
                raise UserError(f"{str(path)!r} holds neither policy.safetensors nor checkpoints/ckpt_*.pt")
            return _checkpoint_policy(newest)
    else:
        weights = path
    if not weights.is_file():
        raise UserError(f"no policy weights at {str(weights)!r} (give a policy.safetensors file or a run directory)")
    if weights.suffix == ".pt":  # a learner checkpoint (ckpt_*.pt), not a policy file
        return _checkpoint_policy(weights)
    try:
        policy, _version = load_weights_file(weights)
    except ConfigError as err:
        raise UserError(str(err)) from None
    return policy


def _checkpoint_policy(path: Path) -> SosPolicy:
    """The policy inside a learner checkpoint; its networks' sizes come from the run's ``config.yaml``."""
    from actors.run_config import load_run_config
    from learner.checkpoint import CheckpointError, load_checkpoint
    from learner.config import ConfigError
    from learner.policy import Policy as SosPolicy
    from learner.trainer import ACTING_TAU_KEY

    config_path = path.resolve().parent.parent / "config.yaml"
    if not config_path.is_file():
        raise UserError(f"{str(path)!r} is a learner checkpoint outside its run directory (no "
                        f"{str(config_path)!r} beside its folder): give the run directory or its policy.safetensors")
    try:
        config = load_run_config(config_path)
        learner = load_checkpoint(path)["learner"]
        policy = SosPolicy(config.model, config.grouping, seed=config.seed)
        policy.load_state_dict(learner["policy"])
        policy.acting_tau = learner.get(ACTING_TAU_KEY)  # learner.tau_from_heldout's threshold; None: grouping.tau
        if config.algorithm.value in ("qmix", "vdn"):  # acts on its Q-values (greedy play ignores epsilon)
            policy.q_epsilon = 0.0
    except (CheckpointError, ConfigError) as err:
        raise UserError(str(err)) from None
    except (KeyError, TypeError, AttributeError, RuntimeError) as err:
        raise UserError(f"{str(path)!r} is not a learner checkpoint of this service ({type(err).__name__})") from None
    return policy


def trained_map_seed(checkpoint: Path) -> int:
    """The map seed recorded in a policy's metadata by ``sosmarl train`` (0 when it carries none)."""
    from learner.weights_io import read_metadata

    weights = checkpoint / "policy.safetensors" if checkpoint.is_dir() else checkpoint
    try:
        return int(read_metadata(weights.read_bytes()).get("map_seed", 0))
    except (OSError, ValueError):
        return 0
