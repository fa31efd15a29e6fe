"""Checkpoints: written atomically, read back without unpickling code.

A checkpoint is one ``torch.save`` file whose content is restricted to what
``torch.load(weights_only=True)`` accepts (tensors, dicts, lists, tuples,
numbers, strings, booleans, None), so loading a file from an untrusted source
can never run code. It is written with ``common.atomic.atomic_write_bytes``
(temporary file, fsync, ``os.replace``; re-exported here for the run
directory's writers): a reader sees either the old checkpoint or the new one,
never half of one.
"""

from __future__ import annotations

import io
import re
from pathlib import Path
from typing import Any

from common.atomic import atomic_write_bytes
from common.input_error import InputError

__all__ = [
    "CHECKPOINT_PATTERN", "CheckpointError", "atomic_write_bytes", "checkpoint_path", "latest_checkpoint",
    "load_checkpoint", "prune_checkpoints", "readable_checkpoint", "save_checkpoint",
]

CHECKPOINT_PATTERN = re.compile(r"^ckpt_(\d{9})\.pt$")


class CheckpointError(InputError):
    """A checkpoint file is missing, unreadable or not one of ours."""


def save_checkpoint(payload: dict[str, Any], path: str | Path) -> Path:
    """Save a weights-only payload atomically; returns the final path."""
    import torch  # here, not at import: the run directory's writers are used before torch is needed

    buffer = io.BytesIO()
    torch.save(payload, buffer)
    path = Path(path)
    atomic_write_bytes(path, buffer.getvalue())
    return path


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load a checkpoint with ``weights_only=True`` (no code is ever unpickled)."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # a corrupt or foreign file: say which, do not leak the unpickler's traceback
        raise CheckpointError(f"checkpoint {str(path)!r} cannot be read safely: {type(err).__name__}: {err}") from None
    if not isinstance(payload, dict):
        raise CheckpointError(f"checkpoint {str(path)!r} does not hold a dict")
    return payload


def checkpoint_path(directory: str | Path, step: int) -> Path:
    """The file name of the checkpoint taken after ``step`` learner updates."""
    return Path(directory) / f"ckpt_{step:09d}.pt"


def latest_checkpoint(directory: str | Path) -> Path | None:
    """The newest complete checkpoint in ``directory`` (temp files are never matched)."""
    directory = Path(directory)
    if not directory.is_dir():
        return None
    found = sorted(p for p in directory.iterdir() if CHECKPOINT_PATTERN.match(p.name))
    return found[-1] if found else None


def readable_checkpoint(directory: str | Path) -> tuple[Path | None, list[str]]:
    """The newest checkpoint in ``directory`` that loads, and one line per newer one that did not.

    A crash cannot tear a checkpoint (they are written atomically), but a disk fault or a copy can:
    resume then falls back to the previous complete checkpoint instead of failing. Raises
    CheckpointError, naming the files, when checkpoints exist and none of them loads.
    """
    directory = Path(directory)
    if not directory.is_dir():
        return None, []
    found = sorted((p for p in directory.iterdir() if CHECKPOINT_PATTERN.match(p.name)), reverse=True)
    skipped: list[str] = []
    for path in found:
        try:
            payload = load_checkpoint(path)
        except CheckpointError as err:
            skipped.append(str(err))
            continue
        if "learner" not in payload or "counters" not in payload:
            skipped.append(f"checkpoint {str(path)!r} is not a learner checkpoint of this service")
            continue
        return path, skipped
    if skipped:
        raise CheckpointError(f"no readable checkpoint in {str(directory)!r}: {'; '.join(skipped)}")
    return None, []


def prune_checkpoints(directory: str | Path, keep: int) -> None:
    """Delete all but the ``keep`` newest checkpoints."""
    directory = Path(directory)
    found = sorted(p for p in directory.iterdir() if CHECKPOINT_PATTERN.match(p.name))
    for old in found[:-keep] if keep > 0 else []:
        old.unlink(missing_ok=True)
