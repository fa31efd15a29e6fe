"""``make_env``: a PettingZoo env from a scenario name or an ASCII map, in one call."""

from __future__ import annotations

from pathlib import Path

from env_server.constants import Mode
from env_server.errors import BoxPushError
from env_server.pz_env import BoxPushParallelEnv
from env_server.scenarios import Scenario, build_layout, get_scenario, scenario_from_ascii

DEFAULT_OBS_BOXES = 3
"""x: how many nearest boxes each agent observes (the paper's default)."""


def resolve_scenario(
    scenario: str | Scenario | None = None,
    *,
    ascii_map: str | Path | None = None,
    mode: str | Mode | None = None,
    **overrides: object,
) -> Scenario:
    """The scenario ``make_env`` would build: a registry name (or Scenario) or an ASCII map, plus overrides.

    ``ascii_map`` is map text (any string with a newline) or a file path.
    ``mode`` overrides the scenario's mode; an ASCII map is close mode unless
    told otherwise. ``overrides`` are Scenario fields (``max_steps=50``).
    """
    if (scenario is None) == (ascii_map is None):
        raise BoxPushError("give exactly one of a scenario name or ascii_map")
    if ascii_map is not None:
        resolved = scenario_from_ascii(ascii_map, Mode.CLOSE if mode is None else mode)
    elif isinstance(scenario, Scenario):
        resolved = scenario
    elif isinstance(scenario, str):
        resolved = get_scenario(scenario)
    else:
        raise BoxPushError(f"scenario must be a registry name or a Scenario, got {type(scenario).__name__}")
    if mode is not None and ascii_map is None:
        overrides["mode"] = mode
    return resolved.with_overrides(**overrides)


def env_from_scenario(
    scenario: Scenario,
    *,
    seed: int | None = None,
    render_mode: str | None = None,
    obs_boxes: int = DEFAULT_OBS_BOXES,
    far_boxes: bool = False,
) -> BoxPushParallelEnv:
    """A ParallelEnv of ``scenario``: the map from ``seed`` (0 when None), placements seeded by ``seed``; with
    ``far_boxes`` free box slots show the boxes beyond the window (``model.far_boxes``)."""
    layout = build_layout(scenario, 0 if seed is None else seed)
    return BoxPushParallelEnv(
        layout,
        mode=scenario.mode,
        max_steps=scenario.max_steps,
        obs_boxes=obs_boxes,
        seed=seed,
        render_mode=render_mode,
        name=scenario.name,
        far_boxes=far_boxes,
    )


def make_env(
    scenario: str | Scenario | None = None,
    *,
    ascii_map: str | Path | None = None,
    mode: str | Mode | None = None,
    seed: int | None = None,
    render_mode: str | None = None,
    obs_boxes: int = DEFAULT_OBS_BOXES,
    **overrides: object,
) -> BoxPushParallelEnv:
    """A PettingZoo ``ParallelEnv`` of the box-pushing world.

    scenario: a registry name such as ``"close-2b4a-30"`` (``sosmarl
    scenarios`` lists them) or a Scenario; or ``ascii_map``: map text or a
    file path (``#`` wall, ``.`` floor, ``A`` agent, ``B`` 2x2 box, ``G`` goal).
    mode: ``"close"`` / ``"normal"``; None keeps the scenario's mode (close
    for ASCII maps). seed: fixes the generated map and the placements of the
    first episode; None gives the scenario's seed-0 map with fresh random
    placements. overrides: Scenario fields, e.g. ``max_steps=50, n_agents=6``.
    Bad input raises ``BoxPushError`` naming the problem.
    """
    resolved = resolve_scenario(scenario, ascii_map=ascii_map, mode=mode, **overrides)
    return env_from_scenario(resolved, seed=seed, render_mode=render_mode, obs_boxes=obs_boxes)
