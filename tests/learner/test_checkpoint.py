from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from learner.checkpoint import (
    CheckpointError,
    atomic_write_bytes,
    checkpoint_path,
    latest_checkpoint,
    load_checkpoint,
    prune_checkpoints,
    save_checkpoint,
)


def test_round_trip_weights_only(tmp_path: Path) -> None:
    payload = {"model": {"w": torch.arange(6.0).reshape(2, 3)}, "step": 7, "rng": torch.get_rng_state()}
    path = save_checkpoint(payload, checkpoint_path(tmp_path, 7))
    back = load_checkpoint(path)
    assert back["step"] == 7
    assert torch.equal(back["model"]["w"], payload["model"]["w"])
    assert torch.equal(back["rng"], payload["rng"])


def test_untrusted_pickle_is_refused(tmp_path: Path) -> None:
    class Evil:
        def __reduce__(self):  # would run code under a plain pickle load
            return (os.system, ("echo pwned",))

    bad = tmp_path / "ckpt_000000001.pt"
    torch.save({"x": Evil()}, bad)
    with pytest.raises(CheckpointError, match="cannot be read safely"):
        load_checkpoint(bad)


def test_missing_and_latest_and_prune(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "nope.pt")
    assert latest_checkpoint(tmp_path) is None
    for step in (3, 10, 5):
        save_checkpoint({"step": step}, checkpoint_path(tmp_path, step))
    (tmp_path / ".ckpt_000000099.pt.abc.tmp").write_bytes(b"partial")  # a crash mid-write leaves only this
    assert latest_checkpoint(tmp_path) == checkpoint_path(tmp_path, 10)
    prune_checkpoints(tmp_path, keep=2)
    assert sorted(p.name for p in tmp_path.glob("ckpt_*.pt")) == ["ckpt_000000005.pt", "ckpt_000000010.pt"]


def test_failed_write_keeps_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "f.bin"
    atomic_write_bytes(target, b"old")

    def boom(*_args: object) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        atomic_write_bytes(target, b"new")
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["f.bin"]
