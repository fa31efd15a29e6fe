"""The seams of the driver's loop (``actors.driver.TrainingLoop``): what it asks of the actors (:class:`Links`), of
TensorBoard (:class:`Board`) and of the probe pool (:class:`ProbeSource`), and the two records it starts from.

Small Protocols, so that the loop's handlers run on plain fakes in the tests (tests/actors/test_driver.py) and on
Ray in the service (``actors.wiring.RayLinks``); nothing here imports Ray.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from actors.messages import RunCounters
from actors.metrics import RunMetrics
from actors.run_dir import RunDirectory
from learner.label_batch import LabelBatch
from runstore.recorder import RunRecorder

__all__ = ["Board", "Links", "LoopOutputs", "ProbeSource", "StartingPoint"]


class Links(Protocol):
    """What the loop asks of the actors."""

    def launch_rollout(self, worker_id: int) -> tuple[Any, Any]:
        """Start a rollout on the worker: (batch ref, info ref)."""

    def replace_rollout(self, worker_id: int) -> None:
        """A new worker in the slot of a dead one."""

    def submit_update(self, batch_ref: Any) -> tuple[Any, Any]:
        """Start an update from the batch: (report ref, weights ref)."""

    def publish(self, version: int, weights_ref: Any) -> int:
        """Make the weights the newest in the weight store; the version it held before (raises RayActorError
        when the store is gone)."""

    def add_labels(self, labels: list[LabelBatch]) -> None: ...

    def eval_weights(self, newest_ref: Any) -> Any:
        """A ref of the weights to evaluate now: the learner's moving average (``learner.ema_decay``), or
        ``newest_ref``, the newest published weights, without one."""

    def start_eval(self, weights_ref: Any, seed: int) -> Any:
        """Start a greedy evaluation of the weights: its ref."""

    def save(self, path: Path, counters: RunCounters) -> Any:
        """Start the learner's checkpoint write: its ref."""

    def restarted_learner(self, after_version: int) -> tuple[RunCounters, int, Any] | None:
        """Wait for the restarted learner: its checkpoint's counters, its version (after ``after_version``) and a
        ref of its weights; None when it was only unreachable, not restarted (raises RayActorError when it
        does not come back)."""

    def final_weights(self) -> tuple[int, bytes]:
        """The learner's version and the weights of the run's final policy (its evaluation weights)."""

    def put(self, value: Any) -> Any: ...

    def get(self, ref: Any) -> Any: ...

    def wait(self, refs: list[Any], timeout: float) -> list[Any]:
        """The refs of ``refs`` that are ready (at most one), after at most ``timeout`` seconds."""


class Board(Protocol):
    """Where the curves go besides ``metrics.jsonl`` (``actors.tensorboard_log.TensorBoardLog``)."""

    def progress(self, record: dict[str, Any]) -> None: ...

    def evaluation(self, record: dict[str, Any]) -> None: ...

    def rewind(self, env_steps: int) -> None: ...


class ProbeSource(Protocol):
    """The probe pool as the loop uses it (``actors.probe_pool.ProbePool``)."""

    stats: Any

    def submit(self, request: Any) -> bool: ...

    def poll(self) -> list[LabelBatch]: ...


@dataclass(frozen=True)
class LoopOutputs:
    """Where the loop writes: the run directory, the Prometheus metrics, the run store, TensorBoard (or none)."""

    run_dir: RunDirectory
    metrics: RunMetrics
    recorder: RunRecorder
    board: Board | None = None


@dataclass(frozen=True)
class StartingPoint:
    """Where the loop starts: the learner's counters (its checkpoint's on a resume) and its published weights."""

    counters: RunCounters
    version: int
    weights_ref: Any
