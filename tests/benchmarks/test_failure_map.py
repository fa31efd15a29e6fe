"""benchmarks/failure_map.py: the per-anchor tables, and the pushers-in-place probe on a policy with a known answer."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from learner.weights_io import save_policy
from tests.benchmarks.scripts import load_script
from tests.tiny import always_up_policy

failure_map = load_script("failure_map")


def test_anchor_table_counts_each_box_at_its_start_anchor() -> None:
    box0 = np.array([[[1, 2], [3, 4]], [[1, 2], [5, 5]]])  # [E=2, M=2, 2]
    delivered = np.array([[True, False], [False, False]])
    failed, started = failure_map.anchor_table(box0, delivered, 7, 7)
    assert started[1, 2] == 2 and failed[1, 2] == 1
    assert started[3, 4] == 1 and failed[3, 4] == 1 and started[5, 5] == 1 and failed[5, 5] == 1
    assert started.sum() == 4 and failed.sum() == 3


def test_pushers_in_place_finds_where_always_pushing_up_delivers(tmp_path: Path) -> None:
    # A policy whose actor always picks "up" (its head's bias): pushing up all the way delivers the box from
    # the anchors whose best push is up and that lie below the goal (columns 3 and 4), from no other.
    policy = always_up_policy()
    path = tmp_path / "up.safetensors"
    save_policy(policy, path, version=1)
    rate = failure_map.from_pushers_in_place(path, "close-1b2a-10", 0, copies=2, greedy=True)
    from env_server.core import BoxPushCore
    from env_server.scenarios import build_layout, get_scenario

    core = BoxPushCore(build_layout(get_scenario("close-1b2a-10"), 0), n_envs=1)
    tried = ~np.isnan(rate)
    assert tried.sum() > 10 and (core.best_push_dir[tried] >= 0).all()
    up = tried & (core.best_push_dir == 0)  # up is action 1 = direction 0
    below_goal = np.zeros_like(up)
    below_goal[:, 3:5] = True
    assert up.any() and (rate[up & below_goal] == 1).all() and (rate[up & ~below_goal] == 0).all()
    assert (rate[tried & (core.best_push_dir != 0)] == 0).all()


def test_play_flags_no_collision_for_a_team_that_only_walks_up(tmp_path: Path) -> None:
    # Two agents that both walk up never enter one cell from two sides nor swap (one may follow the other).
    path = tmp_path / "up.safetensors"
    save_policy(always_up_policy(), path, version=1)
    records = failure_map.play(path, "close-1b2a-10", 0, episodes=8, greedy=True)
    assert records["collided"].shape == (8,) and not records["collided"].any()
    # A team that only walks up ends against the wall, in one state for ever: every failure is a cycle.
    failed = ~records["delivered"].all(axis=1)
    assert failed.any() and (records["cycled"][failed]).all() and (records["period"][failed] == 1).all()
    # Its head is sure of "up" (probability 1) until the wall masks it, then ties among the moves left: the
    # cycle's end is less sure than the episode as a whole, and below one half.
    assert (records["tail_confidence"][failed] < records["confidence"][failed]).all()
    assert (records["tail_confidence"][failed] < 0.7).all()


def test_a_state_that_repeats_is_a_cycle_of_its_period_and_a_walk_is_not() -> None:
    boxes = np.zeros((4, 1, 2), np.int64)
    walk = np.array([[[1, 1]], [[1, 2]], [[1, 3]], [[1, 4]]])  # [T, N=1, 2]
    loop = np.array([[[1, 1]], [[1, 2]], [[1, 1]], [[1, 2]]])
    stuck = np.array([[[1, 1]], [[1, 2]], [[1, 2]], [[1, 2]]])
    assert failure_map._cycle_period(walk, boxes) == 0
    assert failure_map._cycle_period(loop, boxes) == 2 and failure_map._cycle_period(stuck, boxes) == 1
    moved = boxes.copy()
    moved[2:] = 5  # the agent is back where it was but the box has moved: not the same state
    assert failure_map._cycle_period(np.array([[[1, 1]], [[1, 2]], [[1, 1]], [[1, 3]]]), moved) == 0
