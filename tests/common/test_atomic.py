"""common.atomic: the one atomic-write helper (checkpoints, policy weights, run files, renders)."""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import IO

import pytest

from common.atomic import atomic_write, atomic_write_bytes


def test_write_creates_parents_and_replaces(tmp_path: Path) -> None:
    target = tmp_path / "a" / "b" / "f.bin"
    assert atomic_write_bytes(target, b"one") == target
    atomic_write_bytes(target, b"two")
    assert target.read_bytes() == b"two"
    assert [p.name for p in target.parent.iterdir()] == ["f.bin"]  # no temporary file left
    assert stat.S_IMODE(target.stat().st_mode) == 0o600  # mkstemp's private default
    atomic_write_bytes(target, b"three", mode=0o644)
    assert stat.S_IMODE(target.stat().st_mode) == 0o644


@pytest.mark.parametrize("where", ["write", "fsync", "replace"])
def test_a_failed_write_leaves_the_old_file_intact(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                   where: str) -> None:
    target = tmp_path / "f.bin"
    atomic_write_bytes(target, b"old")

    def boom(*_args: object) -> None:
        raise OSError("disk full")

    def half_then_fail(fh: IO[bytes]) -> None:
        fh.write(b"ne")  # half of the new content reaches the temporary file
        boom()

    if where != "write":
        monkeypatch.setattr(os, where, boom)
    with pytest.raises(OSError, match="disk full"):
        atomic_write(target, half_then_fail if where == "write" else (lambda fh: fh.write(b"new")))
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["f.bin"]


def test_content_and_directory_reach_the_disk(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    synced: list[int] = []
    real = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(fd), real(fd)))
    atomic_write_bytes(tmp_path / "f.bin", b"x")
    assert len(synced) == 2  # the file, then its directory (the rename)


def test_policy_weights_go_through_the_helper(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("torch")
    import common.atomic
    from learner.policy import Policy
    from learner.weights_io import load_policy, save_policy

    calls: list[Path] = []
    real = common.atomic.atomic_write
    monkeypatch.setattr(common.atomic, "atomic_write", lambda path, write, **kw: (calls.append(Path(path)),
                                                                                    real(path, write, **kw))[1])
    target = tmp_path / "w" / "policy.safetensors"
    save_policy(Policy(), target, version=3)
    assert calls == [target] and load_policy(target)[1] == 3
