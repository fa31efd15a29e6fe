"""``LabelBatch``: the labelled samples a probe worker returns for one request (docs/PROBE.md).

The learner defines what it consumes: the probe workers (``actors.probe``)
build these and the scoring replay (``learner.scoring_update``) stores them.
Plain numpy arrays, no torch, so the record crosses Ray cheaply.

Per-sample arrays lead with the sample axis and then the window axis:
agent samples [S, W, ...], pair samples [P, W, ...], W the request's window
(W' <= the configured window when the episode was younger).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from env_server.constants import WINDOW
from learner.config import ConfigError

__all__ = ["LabelBatch", "SampleKey"]

SampleKey = tuple[int, int, int]
"""(worker_id, env_index, t_end): the rollout worker, its environment copy and the worker's global step counter
at the last step of the window."""

_FIELDS: tuple[tuple[str, type, str], ...] = (
    # name, dtype, axes: S agent samples, P pair samples, W window, C channels, V = WINDOW, X box slots, H GRU width
    ("agent_id", np.int64, "S"),
    ("obs", np.uint8, "SWCVV"),
    ("box_mask", np.bool_, "SWX"),
    ("pos", np.int16, "SW2"),
    ("hidden0", np.float32, "SH"),
    ("sigma", np.float32, "SW"),
    ("pair", np.int64, "P2"),
    ("w", np.float32, "PW"),
    ("w_valid", np.bool_, "PW"),
)


@dataclass(frozen=True)
class LabelBatch:
    """The labelled agent and pair samples of one probe request."""

    key: SampleKey
    """(worker_id, env_index, t_end) of the request these labels belong to."""
    agent_id: np.ndarray
    """int64 [S]: agent index in the environment of each agent sample."""
    obs: np.ndarray
    """uint8 [S, W, C, 11, 11]: the agent's observation grid at each window step."""
    box_mask: np.ndarray
    """bool [S, W, x]: the agent's box-slot mask at each window step."""
    pos: np.ndarray
    """int16 [S, W, 2]: the agent's cell at each window step."""
    hidden0: np.ndarray
    """float32 [S, Hs]: the affect-GRU state before the first window step."""
    sigma: np.ndarray
    """float32 [S, W]: carried-back affect targets."""
    pair: np.ndarray
    """int64 [P, 2]: pair samples as indices into the S agent samples."""
    w: np.ndarray
    """float32 [P, W]: carried-back related targets (0 where not w_valid)."""
    w_valid: np.ndarray
    """bool [P, W]: the pair is a candidate pair (neighbours) at that step; the related loss uses only these."""
    created_at: float
    """time.time() when the rollout worker made the request (for the label lag)."""
    labels_computed: int
    """Labels the probe computed for the request: (agent, step) affect labels plus (pair, step) related labels."""
    compute_seconds: float
    """Wall time the probe worker spent on the request."""

    def __post_init__(self) -> None:
        sizes: dict[str, int] = {"2": 2, "V": WINDOW}
        for name, dtype, pattern in _FIELDS:
            arr = getattr(self, name)
            if not isinstance(arr, np.ndarray) or arr.dtype != dtype:
                got = arr.dtype if isinstance(arr, np.ndarray) else type(arr).__name__
                raise ConfigError(f"LabelBatch.{name} must be a numpy {np.dtype(dtype).name} array, got {got}")
            if arr.ndim != len(pattern):
                raise ConfigError(f"LabelBatch.{name} must have axes [{', '.join(pattern)}], got shape {arr.shape}")
            for axis, (letter, size) in enumerate(zip(pattern, arr.shape)):
                expected = sizes.setdefault(letter, size)
                if size != expected:
                    raise ConfigError(
                        f"LabelBatch.{name} axis {axis} ({letter}) has size {size}, other fields give {expected}"
                    )
        if sizes["W"] < 1:
            raise ConfigError("LabelBatch needs a window of at least one step")
        if self.pair.size and (self.pair.min() < 0 or self.pair.max() >= self.n_agents):
            raise ConfigError(f"LabelBatch.pair indexes agent samples outside 0..{self.n_agents - 1}")
        if len(self.key) != 3:
            raise ConfigError(f"LabelBatch.key must be (worker_id, env_index, t_end), got {self.key!r}")

    @property
    def n_agents(self) -> int:
        """S: agent samples."""
        return int(self.agent_id.shape[0])

    @property
    def n_pairs(self) -> int:
        """P: pair samples."""
        return int(self.pair.shape[0])

    @property
    def window(self) -> int:
        """W: steps of the window."""
        return int(self.sigma.shape[1])
