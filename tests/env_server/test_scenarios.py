"""Scenario registry: names, paper coverage, building every map, overrides, errors, the arena."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from env_server.ascii_map import load_ascii, to_ascii
from env_server.constants import UNREACHABLE, Mode
from env_server.errors import BoxPushError
from env_server.layout import Layout
from env_server.maps import floor_components
from env_server.potential import box_potential
from env_server.scenarios import (
    SCENARIOS,
    MapKind,
    Scenario,
    apply_overrides,
    build_layout,
    get_scenario,
    list_scenarios,
    scenario_from_ascii,
)

ARENA = Path(__file__).resolve().parents[2] / "env_server" / "arenas" / "arena_35.txt"

# (mode, boxes, agents, side) of every setting in the paper's Tables I-IV and VI.
PAPER_SETTINGS = {
    "I": {(m, b, a, 30) for m in ("normal", "close") for b, a in ((2, 4), (4, 8), (6, 12))},
    "II": {("close", b, a, 30) for b, a in ((2, 4), (4, 10), (10, 20), (15, 30), (20, 40))},
    "III": {("close", 50, 100, 100), ("close", 300, 600, 300), ("close", 500, 1000, 300)},
    "IV": {("close", 5, 10, 30), ("close", 10, 20, 30), ("close", 50, 100, 100)},
    "VI": {("close", 4, 8, 35)},
}


def _key(s: Scenario) -> tuple[str, int, int, int]:
    return (s.mode.value, s.n_boxes, s.n_agents, s.height)


# ---------------------------------------------------------------- registry


def test_names_follow_the_scheme_and_are_unique() -> None:
    names = [s.name for s in SCENARIOS]
    assert len(names) == len(set(names))
    for s in SCENARIOS:
        match = re.fullmatch(r"(close|normal|arena)-(\d+)b(\d+)a-(\d+)", s.name)
        assert match, s.name
        prefix, boxes, agents, size = match.groups()
        assert prefix == ("arena" if s.map_kind is MapKind.ASCII else s.mode.value)
        assert (int(boxes), int(agents), int(size)) == (s.n_boxes, s.n_agents, s.height) and s.height == s.width


def test_registry_holds_every_paper_setting_with_its_table() -> None:
    assert list_scenarios() == SCENARIOS
    paper = [s for s in SCENARIOS if s.paper_table != "smoke"]
    by_key = {_key(s): s for s in paper}
    for table, settings in PAPER_SETTINGS.items():
        for setting in settings:
            assert setting in by_key, f"Table {table}: {setting} missing"
            assert table in by_key[setting].paper_table.split(", ")
    assert set(by_key) == set().union(*PAPER_SETTINGS.values())


def test_step_limits() -> None:
    assert get_scenario("close-50b100a-100").max_steps == 2000
    assert get_scenario("close-300b600a-300").max_steps == 5000
    assert get_scenario("close-500b1000a-300").max_steps == 7000
    assert {s.max_steps for s in SCENARIOS if s.height <= 35 and s.paper_table != "smoke"} == {300}
    assert get_scenario("close-1b2a-10").max_steps == 50


@pytest.mark.parametrize("name", [s.name for s in SCENARIOS])
def test_every_scenario_builds(name: str) -> None:
    scenario = get_scenario(name)
    layout = build_layout(scenario, seed=7)
    assert (layout.height, layout.width) == (scenario.height, scenario.width)
    counts = (layout.n_agents, layout.n_boxes, len(layout.goals))
    assert counts == (scenario.n_agents, scenario.n_boxes, scenario.n_goals)
    assert layout.fixed_starts == (scenario.map_kind is MapKind.ASCII)
    labels, sizes = floor_components(layout.walls)
    assert len(sizes) == 1  # one floor region: every agent can walk everywhere
    potential = box_potential(layout.walls, layout.goal_mask)
    assert ((potential > 0) & (potential < UNREACHABLE)).sum() >= scenario.n_boxes


def test_same_seed_same_map_other_seed_other_map() -> None:
    scenario = get_scenario("close-4b8a-30")
    a, b, c = build_layout(scenario, 3), build_layout(scenario, 3), build_layout(scenario, 4)
    assert np.array_equal(a.walls, b.walls) and np.array_equal(a.goals, b.goals)
    assert not np.array_equal(a.walls, c.walls)
    assert a.agents is None and a.boxes is None
    # The map depends on the map parameters only: the cooperation mode does not change it.
    normal = build_layout(get_scenario("normal-4b8a-30"), 3)
    assert np.array_equal(a.walls, normal.walls) and np.array_equal(a.goals, normal.goals)


def test_open_map_scenario_builds() -> None:
    scenario = apply_overrides(get_scenario("close-10b20a-30"), ["map_kind=open", "obstacle_density=0.2"])
    layout = build_layout(scenario, 0)
    assert layout.walls[1:-1, 1:-1].mean() >= 0.2
    assert np.array_equal(layout.walls, build_layout(scenario, 0).walls)


# ---------------------------------------------------------------- lookup and overrides


def test_unknown_scenario_lists_close_matches() -> None:
    with pytest.raises(BoxPushError, match=r"unknown scenario 'close-2b4a-3'; did you mean close-2b4a-30"):
        get_scenario("close-2b4a-3")
    with pytest.raises(BoxPushError, match=r"unknown scenario 'maze'; known scenarios: normal-2b4a-30, .*arena-4b8a"):
        get_scenario("maze")


def test_overrides_parse_types_and_record_the_change_in_the_name() -> None:
    base = get_scenario("close-2b4a-30")
    changed = apply_overrides(base, ["max_steps=50", "mode=normal", " loop_fraction = 0.5", "n_boxes=3"])
    assert changed.max_steps == 50 and changed.mode is Mode.NORMAL and changed.loop_fraction == 0.5
    assert changed.n_boxes == 3 and changed.n_agents == base.n_agents
    assert changed.name == "close-2b4a-30[max_steps=50,mode=normal,loop_fraction=0.5,n_boxes=3]"
    assert apply_overrides(base, []) is base
    assert base.with_overrides(name="mine", n_goals=2).name == "mine"
    assert base.with_overrides(mode="normal").mode is Mode.NORMAL


@pytest.mark.parametrize(
    ("setting", "message"),
    [
        ("colour=red", r"unknown scenario setting 'colour' in 'colour=red'; settings: name, mode,"),
        ("max_steps", r"bad setting 'max_steps': expected key=value"),
        ("max_steps=lots", r"bad value 'lots' for max_steps: expected an integer"),
        ("loop_fraction=some", r"bad value 'some' for loop_fraction: expected a number"),
        ("mode=strong", r"bad value 'strong' for mode: expected one of close, normal"),
        ("map_kind=cave", r"bad value 'cave' for map_kind: expected one of maze, open, ascii"),
        ("max_steps=0", r"max_steps must be an integer >= 1, got 0"),
        ("loop_fraction=1.5", r"loop_fraction must be a number in \[0, 1\], got 1.5"),
        ("corridor_width=1", r"corridor_width must be an integer >= 2, got 1"),
        ("n_agents=1", r"close mode needs at least 2 agents to push a box, got n_agents=1"),
        ("map_kind=ascii", r"map_kind=ascii needs ascii_map"),
    ],
)
def test_bad_overrides_name_the_problem(setting: str, message: str) -> None:
    with pytest.raises(BoxPushError, match=message):
        apply_overrides(get_scenario("close-2b4a-30"), [setting])


def test_with_overrides_rejects_unknown_keys_and_bad_types() -> None:
    base = get_scenario("close-2b4a-30")
    with pytest.raises(BoxPushError, match=r"unknown scenario setting 'boxes'"):
        base.with_overrides(boxes=3)
    with pytest.raises(BoxPushError, match=r"n_boxes must be an integer >= 1, got 2.5"):
        base.with_overrides(n_boxes=2.5)
    with pytest.raises(BoxPushError, match=r"n_boxes must be an integer >= 1, got True"):
        base.with_overrides(n_boxes=True)
    with pytest.raises(BoxPushError, match=r"ascii_map is set but map_kind is maze"):
        base.with_overrides(ascii_map=str(ARENA))


# ---------------------------------------------------------------- capacity


def test_too_many_boxes_or_agents_are_rejected() -> None:
    base = get_scenario("close-2b4a-30")
    with pytest.raises(BoxPushError, match=r"scenario close-2b4a-30\[n_boxes=300\]: more boxes than fit: .* for \d+ "):
        build_layout(base.with_overrides(n_boxes=300), 0)
    with pytest.raises(BoxPushError, match=r"more agents than fit: \d+ floor cells are left beside 2 boxes, n_agents=900$"):
        build_layout(base.with_overrides(n_agents=900), 0)


# ---------------------------------------------------------------- ASCII maps and the arena


def test_arena_parses_with_8_agents_4_boxes_4_goals() -> None:
    layout = load_ascii(ARENA)
    assert (layout.height, layout.width) == (35, 35)
    assert (layout.n_agents, layout.n_boxes, len(layout.goals)) == (8, 4, 4)
    arena = get_scenario("arena-4b8a-35")
    assert arena.map_kind is MapKind.ASCII and arena.mode is Mode.CLOSE and arena.paper_table == "VI"
    built = build_layout(arena, 0)
    assert np.array_equal(built.walls, layout.walls) and np.array_equal(built.boxes, layout.boxes)
    assert np.array_equal(build_layout(arena, 5).agents, layout.agents)  # fixed starts ignore the seed


def _push_home(layout: Layout) -> int:
    """A witness that the map is solvable in close mode: push the boxes home one at a time.

    Each box follows its potential (other boxes count as walls) downhill; every
    push needs both pusher cells reachable on foot from where the pushing pair
    stands (all agents start in one region, so the pair may be any two). Returns
    the number of pushes; fails the test when some box can never be brought home.
    """
    boxes = {i: (int(r), int(c)) for i, (r, c) in enumerate(layout.boxes)}
    agents = layout.agents.astype(int)
    pair = [tuple(agents[0]), tuple(agents[1])]
    pushes = 0
    while boxes:
        for i in sorted(boxes):
            blocked = layout.walls.copy()
            for j, (r, c) in boxes.items():
                if j != i:
                    blocked[r : r + 2, c : c + 2] = True
            potential = box_potential(blocked, layout.goal_mask)
            r, c = boxes[i]
            if potential[r, c] >= UNREACHABLE:
                continue
            while potential[r, c] > 0:
                walk = blocked.copy()
                walk[r : r + 2, c : c + 2] = True
                labels, _ = floor_components(walk)
                here = {labels[p] for p in pair}
                for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                    if potential[r + dr, c + dc] != potential[r, c] - 1:
                        continue
                    behind = [(r + 2, c), (r + 2, c + 1)] if dr < 0 else [(r - 1, c), (r - 1, c + 1)]
                    if dc:
                        behind = [(r, c + 2), (r + 1, c + 2)] if dc < 0 else [(r, c - 1), (r + 1, c - 1)]
                    if all(not walk[p] and labels[p] in here for p in behind):
                        pair = [(p[0] + dr, p[1] + dc) for p in behind]
                        r, c = r + dr, c + dc
                        pushes += 1
                        break
                else:
                    pytest.fail(f"box {i} stuck at anchor ({r}, {c}):\n{to_ascii(layout)}")
            del boxes[i]
            break
        else:
            pytest.fail(f"no remaining box {sorted(boxes)} can reach a goal")
    return pushes


def test_arena_is_solvable() -> None:
    layout = build_layout(get_scenario("arena-4b8a-35"), 0)
    pushes = _push_home(layout)
    assert 0 < pushes < get_scenario("arena-4b8a-35").max_steps


def _ascii_layout(text: str) -> Layout:
    return build_layout(scenario_from_ascii(text, Mode.CLOSE, 50), 0)


def test_push_home_witness_counts_pushes_and_can_fail() -> None:
    solvable = "#########\n#......G#\n#A.BB...#\n#A.BB...#\n#.......#\n#########\n"
    assert _push_home(_ascii_layout(solvable)) == 4
    # The box fills the corridor: it could slide to the goal, but the agents can never get behind it.
    blocked = "##########\n#G.A.BB..#\n#..A.BB..#\n##########\n"
    with pytest.raises(pytest.fail.Exception, match=r"box 0 stuck at anchor \(1, 5\)"):
        _push_home(_ascii_layout(blocked))


def test_scenario_from_ascii_file_and_text() -> None:
    from_file = scenario_from_ascii(ARENA, "close", 120)
    assert from_file.name == "arena_35-4b8a-35" and from_file.max_steps == 120
    sizes = (from_file.height, from_file.width, from_file.n_agents, from_file.n_boxes, from_file.n_goals)
    assert sizes == (35, 35, 8, 4, 4)
    text = "######\n#AA..#\n#.BB.#\n#.BB.#\n#..G.#\n######\n"
    from_text = scenario_from_ascii(text, Mode.NORMAL)
    assert from_text.name == "ascii-1b2a-6" and from_text.mode is Mode.NORMAL and from_text.ascii_map == text
    layout = build_layout(from_text, 0)
    assert to_ascii(layout) == text


def test_ascii_scenario_must_agree_with_its_map() -> None:
    arena = get_scenario("arena-4b8a-35")
    message = r"scenario arena-4b8a-35\[n_agents=6\]: the ASCII map has n_agents=8 but the scenario sets n_agents=6"
    with pytest.raises(BoxPushError, match=message):
        build_layout(arena.with_overrides(n_agents=6), 0)
    with pytest.raises(BoxPushError, match=r"cannot read map file 'no/such/map.txt'"):
        scenario_from_ascii("no/such/map.txt")
    with pytest.raises(BoxPushError, match=r"box 0 at anchor \(row 1, column 1\) cannot be pushed to any goal"):
        scenario_from_ascii("######\n#BB..#\n#BB..#\n#AA.G#\n######\n")


def test_ascii_boxes_packed_tightly_still_build() -> None:
    # Fixed boxes side by side: no capacity estimate may reject starts the map itself gives.
    text = "##########\n#AABBBB..#\n#AABBBB.G#\n#........#\n##########\n"
    layout = _ascii_layout(text)
    assert layout.n_boxes == 2 and layout.boxes.tolist() == [[1, 3], [1, 5]]


def test_bad_seed_is_rejected() -> None:
    with pytest.raises(BoxPushError, match=r"seed must be a non-negative integer, got -1"):
        build_layout(get_scenario("close-2b4a-30"), -1)


def test_the_two_pair_room_builds_and_steps() -> None:
    from env_server.core import BoxPushCore

    room = get_scenario("close-2b4a-14")
    assert (room.height, room.width, room.n_agents, room.n_boxes, room.n_goals, room.max_steps) == (14, 14, 4, 2, 2, 100)
    assert room.mode is Mode.CLOSE and room.map_kind is MapKind.OPEN
    layout = build_layout(room, 0)
    core = BoxPushCore(layout, n_envs=3, mode=room.mode, max_steps=room.max_steps, seed=0)
    state = core.state()
    assert state.agent_pos.shape == (3, 4, 2) and state.box_pos.shape == (3, 2, 2)
    for _ in range(room.max_steps):
        res = core.step(np.zeros((3, 4), np.int64))
    assert res.truncated.all()
