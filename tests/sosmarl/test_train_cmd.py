"""``sosmarl train`` rejects bad input with one line and exit status 2, before starting Ray."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from sosmarl.cli import main
from tests.sosmarl.train_runs import start_tiny_run, wait_for_updates
from tests.waiting import wait_until


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--set", "rollout.bogus=1"], "bogus"),
        (["--set", "rollout.envs_per_worker=many"], "expected an int"),
        (["--set", "rollout.envs_per_worker=0"], "envs_per_worker must be >= 1"),
        (["--steps", "0"], "--steps must be >= 1"),
        (["--scenario", "close-2b4a-31"], "unknown scenario"),
        (["--set", "scenario_set=[max_stepz=3]"], "unknown scenario setting"),
        (["--set", "probe.neighbour_distance=5"], "must equal grouping.neighbour_distance"),
        (["--set", "probe.labels.window=4"], "'probe.labels.window' is now 'probe.window'"),
    ],
)
def test_bad_train_input_is_one_line(argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["train", "--run-dir", str(tmp_path / "run"), *argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and err[0].startswith("error: ") and message in err[0]
    assert not (tmp_path / "run").exists()  # nothing written for a rejected run


def _unused_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@pytest.mark.slow
def test_an_address_where_no_cluster_listens_fails_in_one_line_within_30_s(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    address = f"127.0.0.1:{_unused_port()}"
    start = time.monotonic()
    code = main(["train", "--run-dir", str(tmp_path / "run"), "--address", address])
    elapsed = time.monotonic() - start
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and elapsed < 30
    assert len(err) == 1 and err[0].startswith("error: no Ray cluster at --address") and address in err[0]
    assert not (tmp_path / "run").exists()


def test_the_address_check_passes_where_something_listens() -> None:
    import socket

    from sosmarl import preflight
    from sosmarl.errors import UserError

    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen()
        preflight.check_ray_address(f"127.0.0.1:{server.getsockname()[1]}", "--address", wait=1.0)
    with pytest.raises(UserError, match="not HOST:PORT"):
        preflight.check_ray_address("127.0.0.1:http", "--address", wait=0.1)
    for left_to_ray in ("auto", "ray://head:10001", "head"):
        preflight.check_ray_address(left_to_ray, "--address", wait=0.1)  # no connection tried


def test_resume_needs_a_run_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", "--resume", str(tmp_path)]) == 2
    assert "not a run directory" in capsys.readouterr().err


def test_config_file_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("rollout:\n  num_workerz: 2\n")
    assert main(["train", "--config", str(bad), "--run-dir", str(tmp_path / "r")]) == 2
    assert "num_workerz" in capsys.readouterr().err


def test_a_scenario_recipe_is_picked_up_from_configs() -> None:
    from actors.run_config import CONFIG_DIR, load_run_config, scenario_config
    from learner.config import GroupingMode

    path = scenario_config("arena-1b2a-10")
    assert path == CONFIG_DIR / "arena-1b2a-10.yaml"
    config = load_run_config(path, ["limits.minutes=1"])
    assert config.scenario == "arena-1b2a-10" and config.grouping.mode is GroupingMode.SINGLE
    assert scenario_config("close-300b600a-300") is None  # no recipe: the defaults
    for recipe in CONFIG_DIR.glob("*.yaml"):  # every shipped recipe loads and names its own scenario
        assert load_run_config(recipe, []).scenario == recipe.stem


@pytest.mark.ray
@pytest.mark.slow
def test_sigterm_stops_a_run_with_a_final_checkpoint(tmp_path: Path) -> None:
    """`ray job stop` sends SIGTERM: the run ends like Ctrl-C, with its final checkpoint and policy, exit 143."""
    run_dir = tmp_path / "run"
    proc = start_tiny_run(run_dir)
    try:
        wait_for_updates(proc, run_dir)
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert code == 143
    assert (run_dir / "policy.safetensors").is_file()
    assert list((run_dir / "checkpoints").glob("ckpt_*.pt"))  # the final one: the periodic ones are 1000 apart


def session_processes(session: int) -> list[int]:
    """The live (not zombie) processes of a session, from /proc (Linux)."""
    alive = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            state, _ppid, _pgrp, sid = (entry / "stat").read_text().rsplit(")", 1)[1].split()[:4]
        except (OSError, ValueError):
            continue
        if int(sid) == session and state != "Z":
            alive.append(int(entry.name))
    return alive


def kill_session(proc: subprocess.Popen[str], timeout: float = 30.0) -> list[int]:
    """SIGKILL the process group of ``proc`` (started with ``new_session``): the driver and the Ray processes it
    started; returns the session's processes still alive after ``timeout`` seconds (none, normally)."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait(timeout=timeout)
    deadline = time.monotonic() + timeout
    while (left := session_processes(proc.pid)) and time.monotonic() < deadline:
        # A process of the session outside the driver's process group (a worker a raylet forked and moved into a
        # group of its own just as the group was killed) is not reached by killpg: kill what is left one by one.
        for pid in left:
            try:
                os.kill(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        time.sleep(0.2)
    return session_processes(proc.pid)


def _checkpointed_updates(run_dir: Path) -> list[int]:
    return sorted(int(p.name[5:14]) for p in (run_dir / "checkpoints").glob("ckpt_*.pt"))


def _records(run_dir: Path, name: str = "metrics.jsonl") -> list[dict[str, Any]]:
    """The complete records of a JSON-lines file a live run may be appending to: a last line without its newline
    is still being written (read mid-write once under load), so it is left for the next read."""
    path = run_dir / name
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().split("\n")[:-1] if line]


@pytest.mark.ray
@pytest.mark.slow
def test_resume_after_a_driver_sigkill_continues_from_the_checkpoint_without_duplicates(tmp_path: Path) -> None:
    """A driver killed with SIGKILL (no handler runs) leaves updates logged past its last checkpoint; `--resume`
    drops them and continues from the checkpoint: counters monotonic, no update logged twice.

    Not checked here: that the first update after the resume is bit-identical to the one the uninterrupted run
    made. In the service it is not (docs/SERVICE.md, "Faults"): that batch comes from rollout workers that
    restart from their seeds, arrives in an order set by timing, and the critic replay and the scoring nets'
    label replay are not checkpointed; the learner's part of it (a checkpointed learner makes the same next
    update on the same batch) is tests/learner/test_update.py::test_resumed_learner_makes_the_same_next_update.
    """
    from learner.checkpoint import load_checkpoint, readable_checkpoint

    run_dir = tmp_path / "run"
    proc = start_tiny_run(run_dir, "--set", "limits.checkpoint_every=3", new_session=True)
    try:
        def past_its_second_checkpoint_or_ended() -> bool:
            saved, records = _checkpointed_updates(run_dir), _records(run_dir)
            return proc.poll() is not None or bool(len(saved) >= 2 and records and records[-1]["updates"] > saved[-1])

        wait_until(past_its_second_checkpoint_or_ended, 180, 0.05, what="an update past the second checkpoint")
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        os.kill(proc.pid, signal.SIGKILL)  # the crash: the driver alone, at once
        assert proc.wait(timeout=30) == -signal.SIGKILL
    finally:
        left = kill_session(proc)  # the Ray processes it started (some outlive their driver for a while)
    assert not left, f"processes of the killed run still alive: {left}"

    ckpt, _ = readable_checkpoint(run_dir / "checkpoints")
    assert ckpt is not None
    payload = load_checkpoint(ckpt)
    k, steps_at_k, version_at_k = (payload["counters"]["updates"], payload["counters"]["env_steps"],
                                   payload["learner"]["version"])
    before = _records(run_dir)
    assert len(_checkpointed_updates(run_dir)) >= 2 and before[-1]["updates"] > k
    assert [r for r in before if r["updates"] == k][0]["policy_version"] == version_at_k

    resumed = subprocess.Popen(
        [sys.executable, "-m", "sosmarl", "train", "--resume", str(run_dir), "--steps", str(steps_at_k + 3 * 32)],
        cwd=Path(__file__).resolve().parents[2], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        start_new_session=True,
    )
    try:
        code = resumed.wait(timeout=180)
    finally:
        kill_session(resumed)
    assert code == 0, resumed.stderr.read() if resumed.stderr else ""

    after = _records(run_dir)
    updates = [r["updates"] for r in after]
    assert updates == sorted(set(updates))  # the records past the checkpoint were dropped
    for key in ("env_steps", "agent_steps", "episodes", "policy_version"):
        values = [r[key] for r in after]
        assert values == sorted(values), key
    assert [r for r in after if r["updates"] <= k] == [r for r in before if r["updates"] <= k]
    first = next(r for r in after if r["updates"] > k)
    assert first["updates"] == k + 1 and first["env_steps"] > steps_at_k and first["policy_version"] > version_at_k
    assert after[-1]["env_steps"] >= steps_at_k + 3 * 32
    final, _ = readable_checkpoint(run_dir / "checkpoints")
    assert final is not None and load_checkpoint(final)["counters"]["updates"] == after[-1]["updates"]
    evals = [r["env_steps"] for r in _records(run_dir, "eval.jsonl")]
    assert evals == sorted(evals) and evals[-1] == after[-1]["env_steps"]  # the resumed run's final evaluation
    # TensorBoard's curves go on the same way: the events past the checkpoint are purged, none twice.
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    board = EventAccumulator(str(run_dir / "tensorboard"))
    board.Reload()
    assert [e.step for e in board.Scalars("train/success_rate")] == [r["env_steps"] for r in after]
    assert [e.step for e in board.Scalars("eval/success_rate")] == evals
    assert "config/text_summary" in board.Tags()["tensors"]
