"""What flows into the probe workers: ``ProbeRequest`` (a window of one env copy) and ``ProbeConfig`` (the
run config's ``probe:`` section: pool size and label settings; docs/PROBE.md).

A request is small on purpose: positions, flags and actions of W consecutive
states, never observations (the probe worker renders those itself from its
own core). The labels it produces come back as ``learner.label_batch.LabelBatch``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from pydantic import Field

from env_server.constants import NUM_ACTIONS
from env_server.state import EnvState
from learner.config import ConfigError, ConfigModel, require
from learner.label_batch import SampleKey

__all__ = ["ProbeConfig", "ProbeRequest"]


class ProbeConfig(ConfigModel):
    """The ``probe:`` section of the run config: the probe pool's size and the labels its workers make.

    One flat section (docs/PROBE.md "Settings"): the pool reads the first four fields, the probe workers
    the label fields, the rollout workers ``window`` and ``request_fraction``. The label settings were a
    nested ``probe.labels`` section before; that spelling is refused with the new key's name.
    """

    num_workers: int = Field(1, ge=0)
    """Probe actors (0 disables labelling: the scoring nets then stay untrained)."""
    max_in_flight: int = Field(2, ge=1)
    """Requests in flight per probe actor (2 hides the round trip)."""
    max_queued: int = Field(64, ge=1)
    """Requests waiting for a probe actor; beyond it the oldest is dropped (counted)."""
    num_cpus: float = Field(0.25, ge=0)
    """Logical CPUs each probe actor requests."""
    affect_threshold: float = Field(0.5, ge=0)
    """affect_inst = 1 when max_u' delta_i(u') exceeds this (one box anchor moving one cell gives delta 1)."""
    gamma_label: float = Field(0.9, ge=0, le=1)
    """Discount of the carry-back along the window: label[k] = max(inst[k], gamma_label * label[k + 1])."""
    neighbour_distance: float = Field(3.0, gt=0)
    """v: candidate pairs are agents at Euclidean cell distance < v; must equal grouping.neighbour_distance."""
    max_agents_per_request: int = Field(16, ge=1)
    """Agent samples per request: every agent with a nonzero label is kept, then others are drawn up to this many."""
    min_negative_pairs: int = Field(4, ge=0)
    """Negative pairs drawn per request even when it has fewer positives (the design's 'as many negatives as
    positives' alone would never show the related net a negative pair from a window without positives)."""
    reach_horizon: int = Field(0, ge=0)
    """h: also label a candidate pair related with gamma_label ** m when both agents could stand at one
    goal-ward push side of a box within m <= h steps (``actors.reach_labels``: labels of what could be, not
    only of what was); 0 turns these labels off (the counterfactual labels alone, the evaluation's truth)."""
    window: int = Field(8, ge=1)
    """W: steps per request (the carry-back horizon); rollout workers cut windows of at most this length."""
    request_fraction: float = Field(0.02, ge=0, le=1)
    """Fraction of env steps (per environment copy) at which a rollout worker samples a request (when
    ``num_workers`` is 0 none is sampled: see ``sampled_fraction``)."""

    SECTION = "probe"
    MERGED_SECTIONS = ("labels",)  # the nested ``probe.labels`` section of before


    @property
    def sampled_fraction(self) -> float:
        """The fraction of steps rollout workers turn into requests: ``request_fraction``, 0 without probe actors."""
        return self.request_fraction if self.num_workers else 0.0


_FIELDS: tuple[tuple[str, type, str], ...] = (
    # name, dtype, axes: W window steps, N agents, M boxes, H GRU width
    ("agent_pos", np.int16, "WN2"),
    ("box_pos", np.int16, "WM2"),
    ("delivered", np.bool_, "WM"),
    ("last_action", np.int8, "WN"),
    ("t", np.int32, "W"),
    ("joint_actions", np.int8, "WN"),
    ("hidden0", np.float32, "NH"),
)


@dataclass(frozen=True)
class ProbeRequest:
    """W consecutive states of ONE environment copy, inside one episode, and the actions taken at them."""

    key: SampleKey
    """(worker_id, env_index, t_end): t_end is the rollout worker's global step counter at the last window step."""
    agent_pos: np.ndarray
    """int16 [W, N, 2]: agent cells at each step."""
    box_pos: np.ndarray
    """int16 [W, M, 2]: box anchors at each step."""
    delivered: np.ndarray
    """bool [W, M]: delivered flags at each step."""
    last_action: np.ndarray
    """int8 [W, N]: the previous step's actions at each step (part of the snapshot)."""
    t: np.ndarray
    """int32 [W]: episode step counter of each state (consecutive: one episode)."""
    joint_actions: np.ndarray
    """int8 [W, N]: the joint action taken at each state."""
    hidden0: np.ndarray
    """float32 [N, Hs]: every agent's affect-GRU state before the first window step."""
    created_at: float
    """time.time() when the request was made (the pool measures the label lag from it)."""

    def __post_init__(self) -> None:
        sizes: dict[str, int] = {"2": 2}
        for name, dtype, pattern in _FIELDS:
            arr = getattr(self, name)
            if not isinstance(arr, np.ndarray) or arr.dtype != dtype:
                got = arr.dtype if isinstance(arr, np.ndarray) else type(arr).__name__
                raise ConfigError(f"ProbeRequest.{name} must be a numpy {np.dtype(dtype).name} array, got {got}")
            if arr.ndim != len(pattern):
                raise ConfigError(f"ProbeRequest.{name} must have axes [{', '.join(pattern)}], got shape {arr.shape}")
            for axis, (letter, size) in enumerate(zip(pattern, arr.shape)):
                if sizes.setdefault(letter, size) != size:
                    raise ConfigError(
                        f"ProbeRequest.{name} axis {axis} ({letter}) has size {size}, other fields give {sizes[letter]}"
                    )
        require(sizes["W"] >= 1, "ProbeRequest needs at least one state")
        require(
            len(self.key) == 3 and all(isinstance(k, (int, np.integer)) and k >= 0 for k in self.key),
            f"ProbeRequest.key must be three non-negative ints (worker_id, env_index, t_end), got {self.key!r}",
        )
        require(
            bool(np.all(np.diff(self.t.astype(np.int64)) == 1)),
            f"ProbeRequest.t must count consecutive steps of one episode, got {self.t.tolist()}",
        )
        require(
            bool(np.all((self.joint_actions >= 0) & (self.joint_actions < NUM_ACTIONS))),
            f"ProbeRequest.joint_actions must lie in 0..{NUM_ACTIONS - 1}",
        )
        require(
            bool(np.array_equal(self.last_action[1:], self.joint_actions[:-1])),
            "ProbeRequest.last_action[k + 1] must equal joint_actions[k] (consecutive states of one copy)",
        )

    @property
    def window(self) -> int:
        """W: states in the window."""
        return int(self.t.shape[0])

    @property
    def n_agents(self) -> int:
        return int(self.agent_pos.shape[1])

    @property
    def n_boxes(self) -> int:
        return int(self.box_pos.shape[1])

    def state(self, k: int) -> EnvState:
        """The snapshot of window step k (views of the request's arrays)."""
        if not 0 <= k < self.window:
            raise ConfigError(f"window step {k} is out of range 0..{self.window - 1}")
        return EnvState(
            agent_pos=self.agent_pos[k], box_pos=self.box_pos[k], delivered=self.delivered[k],
            last_action=self.last_action[k], t=int(self.t[k]),
        )

    @classmethod
    def from_states(
        cls,
        key: SampleKey,
        states: Sequence[EnvState],
        joint_actions: np.ndarray,
        hidden0: np.ndarray,
        created_at: float | None = None,
    ) -> ProbeRequest:
        """Stack W snapshots (``core.snapshot``), the actions int [W, N] taken at them and hidden0 [N, Hs]."""
        require(len(states) >= 1, "from_states needs at least one state")
        acts = np.asarray(joint_actions)
        require(
            np.issubdtype(acts.dtype, np.integer) and acts.dtype != np.bool_
            and bool(np.all((acts >= 0) & (acts < NUM_ACTIONS))),
            f"joint_actions must be integers in 0..{NUM_ACTIONS - 1}",
        )
        return cls(
            key=(int(key[0]), int(key[1]), int(key[2])),
            agent_pos=np.stack([s.agent_pos for s in states]).astype(np.int16),
            box_pos=np.stack([s.box_pos for s in states]).astype(np.int16),
            delivered=np.stack([s.delivered for s in states]).astype(np.bool_),
            last_action=np.stack([s.last_action for s in states]).astype(np.int8),
            t=np.array([s.t for s in states], dtype=np.int32),
            joint_actions=acts.astype(np.int8),
            hidden0=np.asarray(hidden0, dtype=np.float32),
            created_at=time.time() if created_at is None else float(created_at),
        )
