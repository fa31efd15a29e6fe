"""The TensorBoard log of a run (actors.tensorboard_log), read back with TensorBoard's own reader."""

from __future__ import annotations

from pathlib import Path

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from actors.tensorboard_log import TensorBoardLog


def progress_record(env_steps: int, success: float) -> dict[str, object]:
    return {
        "env_steps": env_steps, "updates": env_steps // 100, "success_rate": success, "reach_rate": success,
        "mean_return": 2.0, "steps_per_second": 1000.0, "policy_lag": 2.0, "episodes": 3, "wall_seconds": 1.0,
        "losses": {"policy": -0.1, "entropy": 1.2, "not_a_number": float("nan"), "label": "text"},
        "time_breakdown": {"learner": {"epochs": 3.0}}, "eval": None,
    }


def read(log_dir: Path) -> EventAccumulator:
    board = EventAccumulator(str(log_dir))
    board.Reload()
    return board


def test_records_become_scalars_against_env_steps(tmp_path: Path) -> None:
    log = TensorBoardLog(tmp_path)
    log.config({"scenario": "arena-1b2a-10", "seed": 0})
    for step in (100, 200, 300):
        log.progress(progress_record(step, step / 1000))
    log.evaluation({"env_steps": 300, "success_rate": 0.5, "reach_rate": 0.5, "mean_return": 4.0, "mean_length": 9.0})
    log.close()
    board = read(tmp_path)
    scalars = set(board.Tags()["scalars"])
    assert {"train/success_rate", "train/reach_rate", "train/mean_return", "loss/policy", "loss/entropy",
            "service/steps_per_second", "service/policy_lag", "time/learner/epochs", "eval/success_rate",
            "eval/mean_length"} <= scalars
    assert "loss/not_a_number" not in scalars and "loss/label" not in scalars  # only finite numbers
    assert [(e.step, round(e.value, 6)) for e in board.Scalars("train/success_rate")] == [(100, 0.1), (200, 0.2),
                                                                                          (300, 0.3)]
    assert [(e.step, e.value) for e in board.Scalars("eval/success_rate")] == [(300, 0.5)]
    assert "config/text_summary" in board.Tags()["tensors"]


def test_a_resume_and_a_rewind_drop_the_events_after_the_checkpoint(tmp_path: Path) -> None:
    first = TensorBoardLog(tmp_path)
    for step in (100, 200, 300, 400):
        first.progress(progress_record(step, 0.1))
    first.rewind(200)  # a learner restart from the checkpoint at 200 env steps
    first.progress(progress_record(300, 0.3))
    first.close()  # a sitting that ends; the next one resumes from the checkpoint at 300
    resumed = TensorBoardLog(tmp_path, resume_env_steps=300)
    for step in (400, 500):
        resumed.progress(progress_record(step, 0.5))
    resumed.close()
    events = read(tmp_path).Scalars("train/success_rate")
    assert [e.step for e in events] == [100, 200, 300, 400, 500]
    assert [round(e.value, 6) for e in events] == [0.1, 0.1, 0.3, 0.5, 0.5]


def test_a_rendered_episode_becomes_one_image_summary_of_evenly_spread_frames(tmp_path: Path) -> None:
    import io

    import numpy as np
    from PIL import Image

    frames = [np.full((6, 8, 3), 5 * i, np.uint8) for i in range(40)]  # frame i is all 5 i: the kept ones show
    log = TensorBoardLog(tmp_path)
    log.episode(frames, env_steps=5000, max_frames=4)
    log.episode([], env_steps=6000)  # nothing rendered: nothing written
    log.close()
    board = read(tmp_path)
    assert board.Tags()["images"] == ["episode/frames"]
    (event,) = board.Images("episode/frames")
    grid = np.array(Image.open(io.BytesIO(event.encoded_image_string)))
    assert event.step == 5000 and grid.shape == (6, 4 * 8, 3)  # the four frames side by side
    # frames 0, 13, 26 and 39: the first, the last, and two evenly between
    assert [int(grid[0, 8 * k, 0]) for k in range(4)] == [0, 65, 130, 195]
