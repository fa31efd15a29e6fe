"""TensorBoard event files of a run: ``RUN_DIR/tensorboard/``, every curve against env steps.

What ``metrics.jsonl`` and ``eval.jsonl`` hold, in the format every RL user already reads
(``tensorboard --logdir runs`` shows each run directory as a run, so the runs of a ``sosmarl compare`` lie
side by side). Tags:

    train/{success_rate, reach_rate, mean_return}    the last 100 training episodes (the curriculum's starts)
    eval/{success_rate, reach_rate, mean_return, mean_length}   the greedy evaluations
    loss/<name>                                      every learner figure of the update (losses, entropy,
                                                     grouping statistics), as the learner reports it
    service/{steps_per_second, policy_lag, dropped_batches, curriculum_radius, ...}
    time/<process>/<phase>                           the time breakdown (docs/PERFORMANCE.md)
    episode/frames                                   with ``sosmarl train --gif``: frames of the rendered episode

plus the run config as text. A resumed run rewinds: the writer is opened with ``purge_step`` one past the
checkpoint's env steps, so TensorBoard drops the events an interrupted sitting logged after it (as
``RunDirectory.drop_records_after`` drops those records) and the curve goes on with no duplicate steps.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["TensorBoardLog"]

TRAIN_KEYS = ("success_rate", "reach_rate", "mean_return")
EVAL_KEYS = ("success_rate", "reach_rate", "mean_return", "mean_length")
SERVICE_KEYS = ("steps_per_second", "policy_lag", "dropped_batches", "worker_restarts", "learner_restarts",
                "probe_labels", "probe_label_lag", "updates", "episodes", "wall_seconds", "curriculum_radius")
MAX_EPISODE_FRAMES = 16
"""Frames of a rendered episode kept in its image summary (a grid stays readable; the GIF holds them all)."""


def _number(value: Any) -> float | None:
    """A finite float from a record's value, None for anything else (text, nan, missing)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    value = float(value)
    return value if math.isfinite(value) else None


class TensorBoardLog:
    """The event writer of one run directory (``torch.utils.tensorboard``, imported on first use)."""

    def __init__(self, log_dir: Path, resume_env_steps: int | None = None) -> None:
        """``resume_env_steps``: the env steps of the checkpoint a resumed run starts from (None: a fresh run)."""
        self.log_dir = Path(log_dir)
        self._writer = self._open(None if resume_env_steps is None else resume_env_steps + 1)

    def _open(self, purge_step: int | None) -> Any:
        from torch.utils.tensorboard import SummaryWriter

        return SummaryWriter(log_dir=str(self.log_dir), purge_step=purge_step, flush_secs=30)

    def config(self, run_config: dict[str, Any]) -> None:
        """The run config as text (markdown code block) at step 0."""
        text = json.dumps(run_config, indent=2, default=str)
        self._writer.add_text("config", "```\n" + text + "\n```", 0)

    def progress(self, record: dict[str, Any]) -> None:
        """One ``Progress.as_dict()`` record (after a learner update)."""
        step = int(record["env_steps"])
        scalars: dict[str, float | None] = {f"train/{k}": _number(record.get(k)) for k in TRAIN_KEYS}
        scalars |= {f"service/{k}": _number(record.get(k)) for k in SERVICE_KEYS}
        scalars |= {f"loss/{k}": _number(v) for k, v in (record.get("losses") or {}).items()}
        for process, phases in (record.get("time_breakdown") or {}).items():
            scalars |= {f"time/{process}/{phase}": _number(s) for phase, s in phases.items()}
        for tag, value in scalars.items():
            if value is not None:
                self._writer.add_scalar(tag, value, step)
        # On disk at once, as metrics.jsonl is: a driver killed now must not leave a hole before its checkpoint.
        self._writer.flush()

    def evaluation(self, record: dict[str, Any]) -> None:
        """One evaluation record (``RunDirectory.append_eval``'s)."""
        step = int(record["env_steps"])
        for key in EVAL_KEYS:
            value = _number(record.get(key))
            if value is not None:
                self._writer.add_scalar(f"eval/{key}", value, step)
        self._writer.flush()

    def episode(self, frames: Sequence[np.ndarray], env_steps: int, max_frames: int = MAX_EPISODE_FRAMES) -> None:
        """A rendered episode of the trained policy (uint8 [H, W, 3] frames, as the run's GIF holds them) as one
        image summary of at most ``max_frames`` frames spread evenly from the first to the last, at ``env_steps``.
        An image grid, not a video: TensorBoard's video summary needs moviepy, which the project does not pin."""
        if not frames:
            return
        picks = np.unique(np.linspace(0, len(frames) - 1, min(max_frames, len(frames))).round().astype(int))
        self._writer.add_images("episode/frames", np.stack([frames[i] for i in picks]), env_steps, dataformats="NHWC")
        self._writer.flush()

    def rewind(self, env_steps: int) -> None:
        """The run went back to a checkpoint at ``env_steps`` (a learner restart): later events are dropped."""
        self._writer.close()
        self._writer = self._open(env_steps + 1)

    def close(self) -> None:
        self._writer.close()
