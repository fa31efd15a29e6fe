"""Bad input to ``sosmarl``: one line, exit status 2, before any work is done; one base type for every bad-input error."""

from __future__ import annotations

import ast
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from sosmarl import preflight
from sosmarl.cli import configure_numba_cache, main
from sosmarl.errors import UserError
from tests.project import PACKAGES

ROOT = Path(__file__).resolve().parents[2]


def _one_line_error(capsys: pytest.CaptureFixture[str], *needles: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    errors = [line for line in err if line.startswith("error: ")]
    assert len(errors) == 1, err
    for needle in needles:
        assert needle in errors[0], errors[0]
    return errors[0]


def test_train_rejects_a_metrics_port_in_use(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        code = main(["train", "--run-dir", str(tmp_path / "run"), "--set", f"cluster.metrics_port={port}"])
    assert code == 2
    _one_line_error(capsys, f"cluster.metrics_port={port}", "in use")
    assert not (tmp_path / "run").exists()


def test_train_rejects_a_run_dir_that_is_a_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    target = tmp_path / "file"
    target.write_text("not a folder")
    assert main(["train", "--run-dir", str(target)]) == 2
    _one_line_error(capsys, "--run-dir", "is a file")
    assert target.read_text() == "not a folder"


def test_train_checks_the_gif_before_training(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", "--run-dir", str(tmp_path / "run"), "--gif", "/nodir/x.gif"]) == 2
    _one_line_error(capsys, "--gif", "does not exist")
    assert main(["train", "--run-dir", str(tmp_path / "run"), "--gif", str(tmp_path / "x.png")]) == 2
    _one_line_error(capsys, "must end in .gif")
    assert not (tmp_path / "run").exists()
    # A GIF inside the run directory (the README's main job) is fine: the run creates that folder.
    preflight.check_output_file(tmp_path / "run" / "sub" / "trained.gif", "--gif", ".gif", created=tmp_path / "run")
    with pytest.raises(UserError, match="does not exist"):
        preflight.check_output_file(tmp_path / "elsewhere" / "x.gif", "--gif", ".gif", created=tmp_path / "run")


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU: the request can be met")
def test_train_rejects_a_gpu_request_without_a_gpu(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", "--run-dir", str(tmp_path / "run"), "--set", "cluster.learner_num_gpus=1"]) == 2
    line = _one_line_error(capsys, "cluster.learner_num_gpus=1", "CUDA", "A GPU learner")
    if torch.version.cuda is None:  # the set-up's build: the error says so
        assert f"torch {torch.__version__} is a CPU build" in line


def test_the_learner_reports_a_gpu_that_torch_cannot_use() -> None:
    """On a cluster node with a GPU (Ray gave it) but a CPU build of torch, the learner names both; the driver
    raises that line as a user error instead of training on the CPU (tests/deploy/test_job_submit.py runs it)."""
    from actors.ray_actors import LearnerDeviceError, learner_device_problem
    from common.input_error import InputError
    from learner.device import cuda_problem

    assert learner_device_problem(0) is None and cuda_problem(0) is None
    assert issubclass(LearnerDeviceError, InputError)
    if torch.cuda.is_available():
        assert cuda_problem(1) is None
        return
    line = learner_device_problem(1)
    assert line is not None and "\n" not in line
    assert line.startswith("cluster.learner_num_gpus=1: Ray gave the learner a GPU on node ")
    assert cuda_problem(1) in line and "cluster.learner_num_gpus=0" in line


def test_cluster_resource_check_names_the_missing_resource() -> None:
    preflight.check_cluster_resources({"CPU": 2.0, "GPU": 1.0}, {"GPU": 1.0}, "auto")
    with pytest.raises(UserError, match="asks for 1 GPU but the Ray cluster at auto has 0"):
        preflight.check_cluster_resources({"CPU": 2.0}, {"GPU": 1.0}, "auto")


def test_placement_check_names_the_setting_and_the_labels_the_cluster_has() -> None:
    from actors.run_config import load_run_config

    placement = load_run_config(None, ["placement.rollout=rollout", "placement.learner=learner"]).placement
    preflight.check_placement({"CPU": 3.0, "rollout": 2.0, "learner": 1.0}, placement, "auto")
    with pytest.raises(UserError, match=r"placement.rollout='rollout': no node of the Ray cluster at auto offers "
                                        r"the resource 'rollout' \(custom resources there: learner\)"):
        preflight.check_placement({"CPU": 3.0, "learner": 1.0, "node:127.0.0.1": 1.0}, placement, "auto")


def test_placement_must_name_a_custom_resource() -> None:
    from actors.run_config import load_run_config
    from learner.config import ConfigError

    with pytest.raises(ConfigError, match="placement.rollout must name a custom resource"):
        load_run_config(None, ["placement.rollout=CPU"])
    assert load_run_config(None, ["placement.probe=cpu-nodes"]).placement.request("probe") == {"cpu-nodes": 0.001}


def _run_dir_with_checkpoints(tmp_path: Path, *payloads: bytes) -> Path:
    from actors.run_config import load_run_config
    from actors.run_dir import RunDirectory

    run_dir = RunDirectory(tmp_path / "run")
    run_dir.create(load_run_config(None, ["scenario=arena-1b2a-10"]))
    for i, payload in enumerate(payloads):
        (run_dir.checkpoints / f"ckpt_{(i + 1) * 10:09d}.pt").write_bytes(payload)
    return run_dir.root


def _checkpoint_bytes(tmp_path: Path) -> bytes:
    from learner.checkpoint import save_checkpoint

    path = save_checkpoint({"learner": {"version": 1}, "counters": {"updates": 10}}, tmp_path / "good.pt")
    return path.read_bytes()


def test_resume_of_a_run_whose_only_checkpoint_is_truncated(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = _checkpoint_bytes(tmp_path)
    root = _run_dir_with_checkpoints(tmp_path, good[: len(good) // 2])
    assert main(["train", "--resume", str(root)]) == 2
    _one_line_error(capsys, "no readable checkpoint", "ckpt_000000010.pt")


def test_resume_falls_back_to_the_previous_complete_checkpoint(tmp_path: Path) -> None:
    from learner.checkpoint import CheckpointError, readable_checkpoint

    good = _checkpoint_bytes(tmp_path)
    root = _run_dir_with_checkpoints(tmp_path, good, good[:100])
    path, skipped = readable_checkpoint(root / "checkpoints")
    assert path is not None and path.name == "ckpt_000000010.pt"
    assert len(skipped) == 1 and "ckpt_000000020.pt" in skipped[0]
    (root / "checkpoints" / "ckpt_000000010.pt").write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="no readable checkpoint"):
        readable_checkpoint(root / "checkpoints")
    assert readable_checkpoint(tmp_path / "nowhere") == (None, [])


@pytest.mark.parametrize("damage", ["truncated", "garbage"])
def test_eval_of_a_damaged_checkpoint_is_a_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                          damage: str) -> None:
    good = _checkpoint_bytes(tmp_path)
    root = _run_dir_with_checkpoints(tmp_path, good[: len(good) // 2] if damage == "truncated" else b"garbage")
    ckpt = root / "checkpoints" / "ckpt_000000010.pt"
    for source in (ckpt, root):  # the checkpoint itself, and its run directory (which has no policy file)
        assert main(["eval", "--checkpoint", str(source), "--scenario", "arena-1b2a-10", "--episodes", "1"]) == 2
        _one_line_error(capsys, "ckpt_000000010.pt", "cannot be read safely")


def test_the_cli_catches_a_library_input_error_as_one_line(capsys: pytest.CaptureFixture[str],
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    from learner.checkpoint import CheckpointError
    from sosmarl.commands import scenarios_cmd

    def fail(_args: object) -> int:
        raise CheckpointError("checkpoint 'x.pt' cannot be read safely: EOFError")

    monkeypatch.setattr(scenarios_cmd, "run", fail)
    assert main(["scenarios"]) == 2
    _one_line_error(capsys, "x.pt", "cannot be read safely")


def _value_error_classes() -> list[tuple[str, str]]:
    """(module file, class name) of every class in the project's packages that names ValueError as a base."""
    found = []
    for package in PACKAGES:  # every package pyproject.toml installs
        for source in sorted((ROOT / package).rglob("*.py")):
            for node in ast.walk(ast.parse(source.read_text(), str(source))):
                if isinstance(node, ast.ClassDef) and any(
                        isinstance(base, ast.Name) and base.id == "ValueError" for base in node.bases):
                    found.append((str(source.relative_to(ROOT)), node.name))
    return found


def test_every_bad_input_error_derives_from_the_one_base() -> None:
    from env_server.client import RemoteEnvError
    from env_server.errors import BoxPushError
    from common.input_error import InputError
    from learner.checkpoint import CheckpointError
    from common.config_io import ConfigError
    from protos.arrays import WireError
    from runstore.url import StoreSpecError

    for cls in (UserError, BoxPushError, RemoteEnvError, ConfigError, CheckpointError, StoreSpecError, WireError):
        assert issubclass(cls, InputError) and issubclass(cls, ValueError), cls
    # A new bad-input error must derive from InputError (which the CLI catches), not from ValueError itself.
    assert _value_error_classes() == [("common/input_error.py", "InputError")]


def test_render_rejects_a_binary_map(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    binary = tmp_path / "map.txt"
    binary.write_bytes(bytes(range(256)))
    assert main(["render", "--map", str(binary), "--out", str(tmp_path / "x.png")]) == 2
    _one_line_error(capsys, "not a text file")


def test_render_rejects_an_unwritable_output(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    assert main(["render", "--scenario", "arena-1b2a-10", "--out", str(tmp_path / "no" / "x.png")]) == 2
    _one_line_error(capsys, "does not exist")
    locked = tmp_path / "locked"
    locked.mkdir()
    real_access = os.access
    # The tests may run as root, for whom every folder is writable: the permission answer is what is faked.
    monkeypatch.setattr(os, "access", lambda p, mode: False if Path(p) == locked else real_access(p, mode))
    assert main(["render", "--scenario", "arena-1b2a-10", "--out", str(locked / "x.png")]) == 2
    _one_line_error(capsys, "is not writable")


def test_render_accepts_a_learner_checkpoint(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from actors.run_config import load_run_config
    from actors.run_dir import RunDirectory
    from learner.checkpoint import save_checkpoint
    from learner.policy import Policy
    from learner.update import Learner

    config = load_run_config(ROOT / "configs" / "arena-1b2a-10.yaml")
    run_dir = RunDirectory(tmp_path / "run")
    run_dir.create(config)
    learner = Learner(Policy(config.model, config.grouping, seed=0), config.learner, config.loss)
    ckpt = save_checkpoint({"learner": learner.state_dict(), "counters": {}}, run_dir.checkpoints / "ckpt_000000001.pt")
    for source in (ckpt, run_dir.root):  # the file itself, and a run directory without a policy file yet
        out = tmp_path / "x.png"
        assert main(["render", "--scenario", "arena-1b2a-10", "--steps", "2", "--checkpoint", str(source),
                     "--out", str(out)]) == 0
        assert out.stat().st_size > 0
    stray = tmp_path / "stray.pt"
    stray.write_bytes(ckpt.read_bytes())
    assert main(["render", "--scenario", "arena-1b2a-10", "--checkpoint", str(stray), "--out", str(out)]) == 2
    _one_line_error(capsys, "learner checkpoint outside its run directory")


def test_numba_cache_moves_out_of_an_unwritable_source_tree(tmp_path: Path) -> None:
    env: dict[str, str] = {"XDG_CACHE_HOME": str(tmp_path / "cache")}
    chosen = configure_numba_cache(env, source_root=tmp_path / "read-only-tree")  # no env_server/ to write in
    assert chosen == str(tmp_path / "cache" / "sosmarl" / "numba") and env["NUMBA_CACHE_DIR"] == chosen
    assert Path(chosen).is_dir()
    kept = {"NUMBA_CACHE_DIR": "/somewhere"}
    assert configure_numba_cache(kept, source_root=tmp_path / "read-only-tree") is None
    assert kept == {"NUMBA_CACHE_DIR": "/somewhere"}
    assert configure_numba_cache({}, source_root=ROOT) is None  # a writable checkout keeps numba's default


@pytest.mark.slow  # starts a process (the fast lane starts none)
def test_config_errors_show_before_torch_and_ray_are_imported(tmp_path: Path) -> None:
    code = (
        "import sys\n"
        "from sosmarl.cli import main\n"
        f"rc = main(['train', '--run-dir', {str(tmp_path / 'run')!r}, '--set', 'rollout.bogus=1'])\n"
        "assert rc == 2, rc\n"
        "heavy = [m for m in ('torch', 'ray') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
    )
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert np.char.startswith(result.stderr.strip(), "error: ")


def test_every_help_text_prints_its_percent_signs_once(capsys: pytest.CaptureFixture[str]) -> None:
    # argparse %-formats argument and sub-command help but prints a description as written: "95%%" there
    # reaches the user doubled.
    from sosmarl.cli import _build_parser

    parser, handlers = _build_parser()
    for command in ["", *handlers]:
        with pytest.raises(SystemExit):
            parser.parse_args([command, "--help"] if command else ["--help"])
        text = capsys.readouterr().out
        assert "usage:" in text and "%%" not in text, command
