"""Constants of the box-pushing world shared by every part of the system."""

from __future__ import annotations

import enum

from env_server.errors import BoxPushError

NUM_ACTIONS = 5
"""Per-agent actions: 0 stay, 1 up, 2 down, 3 left, 4 right."""

ACTION_DELTAS: tuple[tuple[int, int], ...] = ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1))
"""(drow, dcol) of each action."""

WINDOW = 11
"""Side of each agent's square observation window, centred on the agent."""

UNREACHABLE = 2**30
"""Potential of a box anchor from which no goal can be reached."""

BOX_SIZE = 2
"""Boxes are BOX_SIZE x BOX_SIZE cells; a box's position is its top-left cell (anchor)."""


class Mode(enum.Enum):
    """Cooperation mode of the push rule."""

    CLOSE = "close"
    """A box moves only when both cells behind it hold agents pushing the same way."""
    NORMAL = "normal"
    """One pusher is enough to move a box."""


def parse_mode(mode: Mode | str) -> Mode:
    """``mode`` as a Mode (an enum member or its value); a clear error otherwise."""
    try:
        return Mode(mode)
    except ValueError:
        raise BoxPushError(f"mode must be one of {[m.value for m in Mode]}, got {mode!r}") from None
