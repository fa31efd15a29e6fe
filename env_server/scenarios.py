"""Scenarios: the named settings of the paper's experiments, and building their maps.

A ``Scenario`` is a frozen description (sizes, counts, step limit, map
generator and its parameters). ``build_layout(scenario, seed)`` turns it into
a ``Layout``: the same scenario and seed always give the same walls and goals;
agent and box starts of generated maps are sampled per episode by the core.

The registry ``SCENARIOS`` holds every setting of the paper's Tables I, II,
III, IV and VI, named ``{mode}-{boxes}b{agents}a-{size}``. Step limits: the
paper gives T = 2000, 5000, 7000 for its Table III maps; for the 30x30 mazes
and the 35x35 arena it gives none, and we use T = 300 (``SMALL_MAP_STEPS``),
for the reasons in ``docs/ENVIRONMENT.md`` ("Maps and scenarios").
"""

from __future__ import annotations

import dataclasses
import difflib
import enum
import numbers
import typing
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from env_server.ascii_map import load_ascii, parse_ascii
from env_server.capacity import check_capacity
from env_server.constants import BOX_SIZE, Mode
from env_server.errors import BoxPushError
from env_server.layout import Layout
from env_server.maps import open_map, place_goals, prim_maze
from env_server.potential import box_potential

SMALL_MAP_STEPS = 300
"""Step limit T of the 30x30 mazes, the 35x35 arena and ``--map`` files by default."""


class MapKind(enum.Enum):
    """Which generator draws a scenario's walls."""

    MAZE = "maze"
    """Randomized Prim's maze with loops (``env_server.maps.prim_maze``)."""
    OPEN = "open"
    """Border walls and scattered obstacle blocks (``env_server.maps.open_map``)."""
    ASCII = "ascii"
    """A hand-made ASCII map with fixed starts (``env_server.ascii_map``)."""


@dataclass(frozen=True)
class Scenario:
    """One setting of the box-pushing world; ``build_layout`` makes its map."""

    name: str
    """Registry name, ``{mode}-{boxes}b{agents}a-{size}``; overrides append ``[key=value,...]``."""
    mode: Mode
    """Cooperation mode of the push rule (close: two pushers, normal: one)."""
    height: int
    """Map rows H, border included."""
    width: int
    """Map columns W, border included."""
    n_agents: int
    """Number of agents N."""
    n_boxes: int
    """Number of 2x2 boxes M."""
    n_goals: int
    """Number of goal cells G (a goal takes any number of boxes: delivered boxes vanish)."""
    max_steps: int
    """Step limit T: the episode is truncated after T steps."""
    map_kind: MapKind = MapKind.MAZE
    """Generator of the walls."""
    corridor_width: int = 4
    """Maze only: floor width of rooms and corridors (4 lets two pushers pass a box and turn it)."""
    wall_thickness: int = 1
    """Maze only: thickness of the walls between rooms."""
    loop_fraction: float = 0.25
    """Maze only: fraction of the walls left between rooms after Prim's tree that are opened (loops)."""
    obstacle_density: float = 0.1
    """Open map only: fraction of the interior covered by obstacle blocks (at least)."""
    ascii_map: str | None = None
    """ASCII only: path of a map file, or the map text itself (any string with a newline)."""
    paper_table: str = ""
    """Which tables of the paper use this setting (e.g. "I, II"); empty for user scenarios."""

    def __post_init__(self) -> None:
        label = self.name if isinstance(self.name, str) and self.name else "<unnamed>"
        if not isinstance(self.name, str) or not self.name:
            raise BoxPushError(f"scenario name must be a non-empty string, got {self.name!r}")
        object.__setattr__(self, "mode", _as_enum(Mode, self.mode, "mode", label))
        object.__setattr__(self, "map_kind", _as_enum(MapKind, self.map_kind, "map_kind", label))
        for key, low in (
            ("height", BOX_SIZE + 2),
            ("width", BOX_SIZE + 2),
            ("n_agents", 1),
            ("n_boxes", 1),
            ("n_goals", 1),
            ("max_steps", 1),
            ("corridor_width", BOX_SIZE),
            ("wall_thickness", 1),
        ):
            value = getattr(self, key)
            if not isinstance(value, numbers.Integral) or isinstance(value, bool) or value < low:
                raise BoxPushError(f"scenario {label}: {key} must be an integer >= {low}, got {value!r}")
            object.__setattr__(self, key, int(value))
        for key, high, closed in (("loop_fraction", 1.0, True), ("obstacle_density", 1.0, False)):
            value = getattr(self, key)
            if not isinstance(value, numbers.Real) or isinstance(value, bool) or not (
                0.0 <= value <= high if closed else 0.0 <= value < high
            ):
                bound = "[0, 1]" if closed else "[0, 1)"
                raise BoxPushError(f"scenario {label}: {key} must be a number in {bound}, got {value!r}")
            object.__setattr__(self, key, float(value))
        if self.mode is Mode.CLOSE and self.n_agents < 2:
            raise BoxPushError(
                f"scenario {label}: close mode needs at least 2 agents to push a box, got n_agents={self.n_agents}"
            )
        if isinstance(self.ascii_map, Path):
            object.__setattr__(self, "ascii_map", str(self.ascii_map))
        if self.ascii_map is not None and not isinstance(self.ascii_map, str):
            raise BoxPushError(
                f"scenario {label}: ascii_map must be a file path or the map text, got {self.ascii_map!r}"
            )
        if self.map_kind is MapKind.ASCII and not self.ascii_map:
            raise BoxPushError(f"scenario {label}: map_kind=ascii needs ascii_map (a file path or the map text)")
        if self.map_kind is not MapKind.ASCII and self.ascii_map is not None:
            raise BoxPushError(
                f"scenario {label}: ascii_map is set but map_kind is {self.map_kind.value}; set map_kind=ascii"
            )
        if not isinstance(self.paper_table, str):
            raise BoxPushError(f"scenario {label}: paper_table must be a string, got {self.paper_table!r}")

    def with_overrides(self, **overrides: object) -> Scenario:
        """A copy with some fields changed; the name records them unless ``name`` is given.

        Unknown keys raise BoxPushError naming them; values are validated as at construction.
        """
        if not overrides:
            return self
        unknown = [key for key in overrides if key not in _FIELD_TYPES]
        if unknown:
            raise BoxPushError(
                f"unknown scenario setting {unknown[0]!r}; settings: {', '.join(_FIELD_TYPES)}"
            )
        if "name" not in overrides:
            changes = ",".join(f"{key}={_show(value)}" for key, value in overrides.items())
            overrides = {**overrides, "name": f"{self.name}[{changes}]"}
        return dataclasses.replace(self, **overrides)


def scenario_name(mode: Mode, n_boxes: int, n_agents: int, size: int | str) -> str:
    """The registry's naming scheme, e.g. ``close-2b4a-30``."""
    return f"{mode.value}-{n_boxes}b{n_agents}a-{size}"


def _paper_scenarios() -> tuple[Scenario, ...]:
    """Every setting of the paper's tables, as literal data."""
    # (mode, boxes, agents, map side, T, goals, tables)
    rows = (
        (Mode.NORMAL, 2, 4, 30, SMALL_MAP_STEPS, 4, "I"),
        (Mode.NORMAL, 4, 8, 30, SMALL_MAP_STEPS, 4, "I"),
        (Mode.NORMAL, 6, 12, 30, SMALL_MAP_STEPS, 4, "I"),
        (Mode.CLOSE, 2, 4, 30, SMALL_MAP_STEPS, 4, "I, II"),
        (Mode.CLOSE, 4, 8, 30, SMALL_MAP_STEPS, 4, "I"),
        (Mode.CLOSE, 6, 12, 30, SMALL_MAP_STEPS, 4, "I"),
        (Mode.CLOSE, 4, 10, 30, SMALL_MAP_STEPS, 4, "II"),
        (Mode.CLOSE, 5, 10, 30, SMALL_MAP_STEPS, 4, "IV"),
        (Mode.CLOSE, 10, 20, 30, SMALL_MAP_STEPS, 4, "II, IV"),
        (Mode.CLOSE, 15, 30, 30, SMALL_MAP_STEPS, 4, "II"),
        (Mode.CLOSE, 20, 40, 30, SMALL_MAP_STEPS, 4, "II"),
        (Mode.CLOSE, 50, 100, 100, 2000, 16, "III, IV"),
        (Mode.CLOSE, 300, 600, 300, 5000, 64, "III"),
        (Mode.CLOSE, 500, 1000, 300, 7000, 64, "III"),
    )
    generated = tuple(
        Scenario(
            name=scenario_name(mode, boxes, agents, side),
            mode=mode,
            height=side,
            width=side,
            n_agents=agents,
            n_boxes=boxes,
            n_goals=goals,
            max_steps=steps,
            paper_table=tables,
        )
        for mode, boxes, agents, side, steps, goals, tables in rows
    )
    arena = Scenario(
        name="arena-4b8a-35",
        mode=Mode.CLOSE,
        height=35,
        width=35,
        n_agents=8,
        n_boxes=4,
        n_goals=4,
        max_steps=SMALL_MAP_STEPS,
        map_kind=MapKind.ASCII,
        ascii_map=str(Path(__file__).with_name("arenas") / "arena_35.txt"),
        paper_table="VI",
    )
    return (*generated, arena)


def _project_scenarios() -> tuple[Scenario, ...]:
    """The project's own settings, not from the paper: the learning smoke tests and the next step up."""
    # The learning smoke test of the whole pipeline (docs/SERVICE.md),
    # a 10x10 open room where one pair must learn to push one box together.
    smoke = Scenario(
        name="close-1b2a-10",
        mode=Mode.CLOSE,
        height=10,
        width=10,
        n_agents=2,
        n_boxes=1,
        n_goals=1,
        max_steps=50,
        map_kind=MapKind.OPEN,
        obstacle_density=0.0,
        paper_table="smoke",
    )
    # The learning smoke test with fixed starts: the pair starts behind the box, two pushes from the goal.
    smoke_fixed = Scenario(
        name="arena-1b2a-10",
        mode=Mode.CLOSE,
        height=10,
        width=10,
        n_agents=2,
        n_boxes=1,
        n_goals=1,
        max_steps=30,
        map_kind=MapKind.ASCII,
        ascii_map=str(Path(__file__).with_name("arenas") / "arena_1b2a_10.txt"),
        paper_table="smoke",
    )
    # Not from the paper: the next step up from close-1b2a-10 (issue 22), two pairs and two boxes in a
    # 14x14 open room with two goals, the room's episode length doubled.
    room = Scenario(
        name="close-2b4a-14",
        mode=Mode.CLOSE,
        height=14,
        width=14,
        n_agents=4,
        n_boxes=2,
        n_goals=2,
        max_steps=100,
        map_kind=MapKind.OPEN,
        obstacle_density=0.0,
        paper_table="smoke",
    )
    return (smoke, room, smoke_fixed)


def list_scenarios() -> tuple[Scenario, ...]:
    """Every registered scenario."""
    return SCENARIOS


def get_scenario(name: str) -> Scenario:
    """The registered scenario of that name; an unknown name raises BoxPushError with close matches."""
    for scenario in SCENARIOS:
        if scenario.name == name:
            return scenario
    names = [scenario.name for scenario in SCENARIOS]
    close = difflib.get_close_matches(str(name), names, n=3, cutoff=0.6)
    hint = f"did you mean {', '.join(close)}?" if close else f"known scenarios: {', '.join(names)}"
    raise BoxPushError(f"unknown scenario {name!r}; {hint} (`sosmarl scenarios` lists them all)")


def apply_overrides(scenario: Scenario, settings: Iterable[str]) -> Scenario:
    """Apply ``--set``-style ``key=value`` strings; a bad key or value raises BoxPushError naming it."""
    overrides: dict[str, object] = {}
    for setting in settings:
        key, sep, text = setting.partition("=")
        key = key.strip()
        if not sep or not key:
            raise BoxPushError(f"bad setting {setting!r}: expected key=value, e.g. max_steps=200")
        if key not in _FIELD_TYPES:
            raise BoxPushError(f"unknown scenario setting {key!r} in {setting!r}; settings: {', '.join(_FIELD_TYPES)}")
        overrides[key] = _parse_value(key, text.strip())
    return scenario.with_overrides(**overrides)


def scenario_from_ascii(
    path_or_text: str | Path, mode: Mode | str = Mode.CLOSE, max_steps: int = SMALL_MAP_STEPS
) -> Scenario:
    """A scenario for a hand-made ASCII map (``--map FILE.txt``): sizes and counts come from the map.

    A ``str`` containing a newline is the map text; anything else is a file path.
    """
    layout = _read_ascii(path_or_text)
    stem = "ascii" if _is_text(path_or_text) else Path(path_or_text).stem
    size = str(layout.height) if layout.height == layout.width else f"{layout.height}x{layout.width}"
    return Scenario(
        name=f"{stem}-{layout.n_boxes}b{layout.n_agents}a-{size}",
        mode=_as_enum(Mode, mode, "mode", stem),
        height=layout.height,
        width=layout.width,
        n_agents=layout.n_agents,
        n_boxes=layout.n_boxes,
        n_goals=len(layout.goals),
        max_steps=max_steps,
        map_kind=MapKind.ASCII,
        ascii_map=str(path_or_text),
    )


def build_layout(scenario: Scenario, seed: int = 0) -> Layout:
    """The map of a scenario: walls, goals and (ASCII maps only) fixed starts.

    The same scenario and seed always give the same walls and goals (ASCII
    maps ignore the seed). Raises BoxPushError, prefixed with the scenario's
    name, when the map cannot hold the boxes and agents with every box able to
    reach a goal, or an ASCII map disagrees with the scenario's sizes.
    """
    if not isinstance(seed, numbers.Integral) or isinstance(seed, bool) or seed < 0:
        raise BoxPushError(f"seed must be a non-negative integer, got {seed!r}")
    try:
        if scenario.map_kind is MapKind.ASCII:
            return _ascii_layout(scenario)
        rng = np.random.default_rng(int(seed))
        if scenario.map_kind is MapKind.MAZE:
            walls = prim_maze(
                scenario.height,
                scenario.width,
                corridor_width=scenario.corridor_width,
                wall_thickness=scenario.wall_thickness,
                loop_fraction=scenario.loop_fraction,
                rng=rng,
            )
        else:
            walls = open_map(scenario.height, scenario.width, obstacle_density=scenario.obstacle_density, rng=rng)
        goals = place_goals(walls, scenario.n_goals, rng)
        layout = Layout(walls=walls, goals=goals, n_agents=scenario.n_agents, n_boxes=scenario.n_boxes)
        check_capacity(layout, box_potential(layout.walls, layout.goal_mask))
        return layout
    except BoxPushError as err:
        raise BoxPushError(f"scenario {scenario.name}: {err}") from None


def _ascii_layout(scenario: Scenario) -> Layout:
    assert scenario.ascii_map is not None  # guaranteed by Scenario validation
    layout = _read_ascii(scenario.ascii_map)
    found = {
        "height": layout.height,
        "width": layout.width,
        "n_agents": layout.n_agents,
        "n_boxes": layout.n_boxes,
        "n_goals": len(layout.goals),
    }
    for key, value in found.items():
        if getattr(scenario, key) != value:
            raise BoxPushError(f"the ASCII map has {key}={value} but the scenario sets {key}={getattr(scenario, key)}")
    # Fixed starts need no capacity check: parse_ascii has checked that every box can reach a goal.
    return layout


def _is_text(path_or_text: str | Path) -> bool:
    return isinstance(path_or_text, str) and "\n" in path_or_text


def _read_ascii(path_or_text: str | Path) -> Layout:
    return parse_ascii(path_or_text) if _is_text(path_or_text) else load_ascii(path_or_text)


_E = typing.TypeVar("_E", bound=enum.Enum)


def _as_enum(kind: type[_E], value: object, key: str, label: str) -> _E:
    if isinstance(value, kind):
        return value
    try:
        return kind(value)
    except ValueError:
        choices = ", ".join(member.value for member in kind)
        raise BoxPushError(f"scenario {label}: {key} must be one of {choices}, got {value!r}") from None


def _parse_value(key: str, text: str) -> object:
    """Parse a ``--set`` value by the field's type; enums and ranges are checked by Scenario itself."""
    kind = _FIELD_TYPES[key]
    if kind is int:
        try:
            return int(text)
        except ValueError:
            raise BoxPushError(f"bad value {text!r} for {key}: expected an integer") from None
    if kind is float:
        try:
            return float(text)
        except ValueError:
            raise BoxPushError(f"bad value {text!r} for {key}: expected a number") from None
    if kind is Mode or kind is MapKind:
        choices = [member.value for member in kind]  # type: ignore[union-attr]
        if text not in choices:
            raise BoxPushError(f"bad value {text!r} for {key}: expected one of {', '.join(choices)}")
        return kind(text)  # type: ignore[operator]
    if key == "ascii_map" and text.lower() in ("", "none"):
        return None
    return text


def _show(value: object) -> str:
    return value.value if isinstance(value, enum.Enum) else str(value)


SCENARIOS: tuple[Scenario, ...] = (*_paper_scenarios(), *_project_scenarios())
"""The registry, in the order of the paper's tables."""

_FIELD_TYPES: dict[str, object] = typing.get_type_hints(Scenario)
"""Field name -> resolved type, for ``--set`` parsing and unknown-key errors."""
