"""Policy weights as bytes and files: a safetensors state dict (no pickle) with the configs in its metadata.

The metadata holds the format marker, the schema version, the policy version
(the learner's update counter), the model and grouping configs, the acting
rule of Q-acting weights (``learner.q_acting``) and whatever a caller adds
with :func:`with_metadata` (the run config and map seed of a run's final
policy). :func:`policy_from_bytes` rebuilds a policy from the weights alone.
What uses it: the learners' published weights (``weights()``, broadcast by
``actors/weights.py``), rollout workers and evaluation loading them, the
policy files of a run (``policy.safetensors``, ``policies/*.safetensors``),
the policy server and the CLI.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import safetensors.torch

from common.atomic import atomic_write_bytes
from learner.config import ConfigError, GroupingConfig, ModelConfig, from_dict, to_dict
from learner.policy import Policy
from learner.q_acting import acting_metadata, epsilon_of

__all__ = [
    "ACTING_TAU_KEY", "SCHEMA_VERSION", "WEIGHTS_FORMAT", "load_policy", "load_weights", "policy_bytes",
    "policy_from_bytes", "read_metadata", "save_policy", "with_metadata",
]

SCHEMA_VERSION = 2
"""Layout version of the saved weights; bumped whenever parameter names or shapes change."""
WEIGHTS_FORMAT = "sosmarl-policy"
"""``format`` metadata entry that marks a safetensors blob as policy weights."""
ACTING_TAU_KEY = "grouping_acting_tau"
"""Metadata entry of ``Policy.acting_tau`` (absent when the policy acts with ``grouping.tau``)."""


def read_metadata(data: bytes) -> dict[str, str]:
    """The metadata of saved policy weights (format, versions, configs, anything extra)."""
    # safetensors layout: little-endian u64 header length, then a JSON header with "__metadata__".
    if len(data) < 8:
        raise ConfigError("policy weights are truncated (shorter than a safetensors header)")
    (length,) = struct.unpack("<Q", data[:8])
    if length > len(data) - 8:
        raise ConfigError("policy weights are truncated (header longer than the data)")
    try:
        header = json.loads(data[8 : 8 + length])
    except ValueError:
        raise ConfigError("policy weights are not a safetensors file (bad header)") from None
    metadata = header.get("__metadata__") or {}
    if metadata.get("format") != WEIGHTS_FORMAT:
        raise ConfigError(f"safetensors data is not SOS-MARL policy weights (format {metadata.get('format')!r})")
    return metadata


def with_metadata(data: bytes, extra: dict[str, str]) -> bytes:
    """Saved policy weights with ``extra`` entries added to their metadata (the tensors are copied as they are)."""
    metadata = {**read_metadata(data), **extra}
    return safetensors.torch.save(safetensors.torch.load(data), metadata=metadata)


def policy_bytes(policy: Policy, version: int) -> bytes:
    """The policy's weights as safetensors bytes, tagged with ``version`` and the model config
    (:func:`with_metadata` adds more, e.g. the run config of a run's final policy)."""
    tensors = {k: v.detach().cpu().contiguous() for k, v in policy.state_dict().items()}
    metadata = {
        "format": WEIGHTS_FORMAT,
        "schema_version": str(SCHEMA_VERSION),
        "policy_version": str(int(version)),
        "model_config": json.dumps(to_dict(policy.model_config)),
        "grouping_config": json.dumps(to_dict(policy.grouping_config)),
    }
    if policy.q_epsilon is not None:
        metadata.update(acting_metadata(policy.q_epsilon))
    if policy.acting_tau is not None:  # the learned grouping's threshold, set from held-out labels
        metadata[ACTING_TAU_KEY] = repr(policy.acting_tau)
    return safetensors.torch.save(tensors, metadata=metadata)


def load_weights(policy: Policy, data: bytes) -> int:
    """Load weights saved by :func:`policy_bytes` into ``policy`` (and its acting rule); returns their version."""
    metadata = read_metadata(data)
    if metadata.get("schema_version") != str(SCHEMA_VERSION):
        raise ConfigError(
            f"policy weights have schema version {metadata.get('schema_version')!r}; "
            f"this code reads {SCHEMA_VERSION}"
        )
    saved = from_dict(ModelConfig, json.loads(metadata["model_config"]))
    if saved != policy.model_config:
        raise ConfigError(f"policy weights were saved for {saved}, not for this policy's {policy.model_config}")
    try:
        tensors = safetensors.torch.load(data)
    except safetensors.SafetensorError as err:
        raise ConfigError(f"policy weights are not readable safetensors data: {err}") from None
    own = policy.state_dict()
    missing = sorted(set(own) - set(tensors))
    unexpected = sorted(set(tensors) - set(own))
    reshaped = sorted(k for k in set(own) & set(tensors) if own[k].shape != tensors[k].shape)
    if missing or unexpected or reshaped:
        # One line, naming the first offender of each kind: the full lists can run to pages.
        parts = [f"{len(keys)} {what} (e.g. {keys[0]})" for what, keys in
                 (("missing", missing), ("unexpected", unexpected), ("of another shape", reshaped)) if keys]
        raise ConfigError(
            "policy weights do not fit this policy (saved by another version of the networks?): "
            + ", ".join(parts)
        )
    policy.load_state_dict({k: v.to(policy.device) for k, v in tensors.items()})
    policy.q_epsilon = epsilon_of(metadata)
    try:
        policy.acting_tau = float(metadata[ACTING_TAU_KEY]) if ACTING_TAU_KEY in metadata else None
    except ValueError:
        raise ConfigError(f"policy weights carry a bad {ACTING_TAU_KEY}: {metadata[ACTING_TAU_KEY]!r}") from None
    return int(metadata["policy_version"])


def policy_from_bytes(data: bytes, grouping: GroupingConfig | None = None, seed: int = 0) -> tuple[Policy, int]:
    """A policy built from the config stored with the weights (grouping overridable); and its version."""
    metadata = read_metadata(data)
    try:
        model = from_dict(ModelConfig, json.loads(metadata["model_config"]))
        if grouping is None:
            grouping = from_dict(GroupingConfig, json.loads(metadata["grouping_config"]))
    except (KeyError, ValueError) as err:
        raise ConfigError(f"policy weights carry a bad config: {err}") from None
    policy = Policy(model, grouping, seed)
    return policy, load_weights(policy, data)


def save_policy(policy: Policy, path: str | Path, version: int) -> None:
    """Write the weights atomically (``common.atomic``: temporary file, fsync, rename) to ``path``."""
    atomic_write_bytes(path, policy_bytes(policy, version))


def load_policy(path: str | Path, grouping: GroupingConfig | None = None, seed: int = 0) -> tuple[Policy, int]:
    """Read weights written by :func:`save_policy`; returns the policy and its version."""
    try:
        data = Path(path).read_bytes()
    except OSError as err:
        raise ConfigError(f"cannot read policy weights {str(path)!r}: {err.strerror}") from None
    return policy_from_bytes(data, grouping, seed)
