"""The ``sosmarl`` command line: ``render`` and ``scenarios``, and one-line errors with exit status 2."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from env_server.factory import make_env
from sosmarl.cli import main
from sosmarl.playback import Decision, random_policy, rollout_frames

MAP = """
##########
#A.......#
#..BB....#
#..BB....#
#........#
#......GG#
#.A......#
##########
"""


def _one_error_line(capsys: pytest.CaptureFixture[str], *needles: str) -> None:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])


def test_render_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "frame.png"
    assert main(["render", "--scenario", "close-2b4a-30", "--out", str(out), "--steps", "3", "--seed", "1"]) == 0
    with Image.open(out) as im:
        assert im.format == "PNG" and im.mode == "RGB" and im.width >= 30 * 2
    assert "wrote" in capsys.readouterr().out


def test_render_gif_has_one_frame_per_state(tmp_path: Path) -> None:
    out = tmp_path / "run.gif"
    assert main(["render", "--scenario", "close-2b4a-30", "--out", str(out), "--steps", "4", "--fps", "8"]) == 0
    with Image.open(out) as im:
        assert im.format == "GIF" and im.n_frames == 5
        assert im.info["duration"] == 120  # GIF timing has 10 ms steps: 1000 / 8 rounds to 120


def test_render_map_file_with_settings(tmp_path: Path) -> None:
    path = tmp_path / "room.txt"
    path.write_text(MAP)
    out = tmp_path / "room.gif"
    args = ["render", "--map", str(path), "--out", str(out), "--steps", "10", "--set", "max_steps=3", "--mode", "normal"]
    assert main(args) == 0
    with Image.open(out) as im:
        assert im.n_frames == 4  # truncated after max_steps=3: start state + 3 steps


def test_render_is_seeded(tmp_path: Path) -> None:
    a, b, c = tmp_path / "a.png", tmp_path / "b.png", tmp_path / "c.png"
    for out, seed in ((a, "5"), (b, "5"), (c, "6")):
        assert main(["render", "--scenario", "close-2b4a-30", "--out", str(out), "--steps", "5", "--seed", seed]) == 0
    with Image.open(a) as ia, Image.open(b) as ib, Image.open(c) as ic:
        assert np.array_equal(np.asarray(ia), np.asarray(ib))
        assert not np.array_equal(np.asarray(ia), np.asarray(ic))


def test_zero_steps_draws_the_start(tmp_path: Path) -> None:
    env = make_env("close-2b4a-30", seed=0, render_mode="rgb_array")
    frames = rollout_frames(env, random_policy(4, 0), 0, seed=0, cell_size=4)
    assert len(frames) == 1 and frames[0].shape[1] == 30 * 4


def test_rollout_takes_any_policy_and_draws_its_groups() -> None:
    env = make_env(ascii_map=MAP, max_steps=20)
    calls: list[np.ndarray] = []

    def pair_policy(env_: object) -> Decision:
        calls.append(env.agent_positions())
        return Decision(np.array([4, 1]), groups=(np.array([0, 0]), np.array([0, 1]), np.array([0.9, 0.1])))

    with_groups = rollout_frames(env, pair_policy, 2, seed=0, cell_size=16)
    plain = rollout_frames(env, lambda _: Decision(np.array([4, 1])), 2, seed=0, cell_size=16)
    assert len(calls) == 2 and len(with_groups) == 3
    np.testing.assert_array_equal(calls[1], [[1, 2], [5, 2]])  # the policy saw the state after one step
    assert not np.array_equal(with_groups[0], plain[0])  # overlay drawn on states with a decision
    np.testing.assert_array_equal(with_groups[-1], plain[-1])  # the last state has no decision


@pytest.mark.parametrize(
    ("argv", "needles"),
    [
        (["render", "--scenario", "close-2b4a-31", "--out", "x.png"], ("unknown scenario", "close-2b4a-30")),
        (["render", "--scenario", "close-2b4a-30", "--out", "x.jpg"], (".png or .gif",)),
        (["render", "--scenario", "close-2b4a-30", "--out", "x.png", "--steps", "-1"], ("--steps",)),
        (["render", "--scenario", "close-2b4a-30", "--out", "x.png", "--set", "max_step=3"], ("max_step",)),
        (["render", "--scenario", "close-2b4a-30", "--out", "x.png", "--set", "max_steps=many"], ("many",)),
        (["render", "--map", "/no/such/map.txt", "--out", "x.png"], ("cannot read",)),
        (["render", "--scenario", "close-2b4a-30", "--out", "/no/such/dir/x.png", "--steps", "0"], ("does not exist",)),
    ],
)
def test_render_errors_are_one_line(
    argv: list[str], needles: tuple[str, ...], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    _one_error_line(capsys, *needles)
    assert list(tmp_path.iterdir()) == []


def test_render_needs_a_source(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["render", "--out", "x.png"])
    assert exit_info.value.code == 2
    assert "--scenario" in capsys.readouterr().err


def test_scenarios_lists_the_registry(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out
    for name in ("close-2b4a-30", "normal-6b12a-30", "close-500b1000a-300", "arena-4b8a-35"):
        assert name in out


def test_bad_fps_is_caught_before_the_rollout(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["render", "--scenario", "close-2b4a-30", "--out", str(tmp_path / "a.gif"), "--fps", "0"]) == 2
    _one_error_line(capsys, "--fps")
