"""Rendering: the vectorised base picture against a per-pixel reference, the overlay, the files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from env_server.ascii_map import parse_ascii
from env_server.errors import BoxPushError
from env_server.layout import Layout
from env_server.render import (
    AGENT_OUTLINE,
    BOX_OUTLINE,
    GRID_SHADE,
    GROUP_LINE,
    MAX_SIDE_PX,
    PALETTE_AGENT,
    PALETTE_BOX,
    PALETTE_FLOOR,
    PALETTE_GOAL,
    PALETTE_WALL,
    default_cell_size,
    render_state,
    save_gif,
    save_png,
)

MAP = """
##############
#............#
#..AA........#
#..BB...###..#
#..BB...###..#
#............#
#.......AA...#
#.......BB...#
#...#...BB..G#
#...#.......G#
#.A......A...#
##############
"""


@pytest.fixture(scope="module")
def layout() -> Layout:
    return parse_ascii(MAP)


def reference_render(layout: Layout, agents: np.ndarray, boxes: np.ndarray, delivered: np.ndarray, s: int) -> np.ndarray:
    """Slow per-pixel drawing of the base picture, written from the style rules alone."""
    h, w = layout.height, layout.width
    thick = max(1, s // 8)
    agent_cells = {(int(r), int(c)) for r, c in agents}
    goal_cells = {(int(r), int(c)) for r, c in layout.goals}
    box_cells: dict[tuple[int, int], tuple[int, int]] = {}
    for b, (r, c) in enumerate(boxes):
        if not delivered[b]:
            for dr in (0, 1):
                for dc in (0, 1):
                    box_cells[(int(r) + dr, int(c) + dc)] = (dr, dc)
    out = np.zeros((h * s, w * s, 3), dtype=np.uint8)
    for r in range(h):
        for c in range(w):
            for y in range(s):
                for x in range(s):
                    on_ring = y < thick or y >= s - thick or x < thick or x >= s - thick
                    if (r, c) in agent_cells:
                        colour = np.array(AGENT_OUTLINE, dtype=np.uint8) if on_ring else np.array(PALETTE_AGENT, dtype=np.uint8)
                    elif (r, c) in box_cells:
                        dr, dc = box_cells[(r, c)]
                        outline = (
                            (dr == 0 and y < thick)
                            or (dr == 1 and y >= s - thick)
                            or (dc == 0 and x < thick)
                            or (dc == 1 and x >= s - thick)
                        )
                        colour = np.array(BOX_OUTLINE, dtype=np.uint8) if outline else np.array(PALETTE_BOX, dtype=np.uint8)
                    elif layout.walls[r, c]:
                        colour = np.array(PALETTE_WALL, dtype=np.uint8)
                    else:
                        colour = np.array(PALETTE_GOAL if (r, c) in goal_cells else PALETTE_FLOOR, dtype=np.uint8)
                        if s >= 4 and (y == 0 or x == 0):
                            colour = (colour * GRID_SHADE).astype(np.uint8)
                    out[r * s + y, c * s + x] = colour
    return out


@pytest.mark.parametrize("s", [3, 5, 8])
def test_base_picture_matches_per_pixel_reference(layout: Layout, s: int) -> None:
    delivered = np.array([False, True])  # the second box is delivered: not drawn
    fast = render_state(layout, layout.agents, layout.boxes, delivered, cell_size=s)
    slow = reference_render(layout, layout.agents, layout.boxes, delivered, s)
    assert fast.dtype == np.uint8 and fast.shape == (layout.height * s, layout.width * s, 3)
    np.testing.assert_array_equal(fast, slow)


def test_cell_colours(layout: Layout) -> None:
    s = 16
    frame = render_state(layout, layout.agents, layout.boxes, np.zeros(2, bool), cell_size=s)

    def centre(r: int, c: int) -> tuple[int, ...]:
        return tuple(int(v) for v in frame[r * s + s // 2, c * s + s // 2])

    assert centre(0, 0) == PALETTE_WALL
    assert centre(1, 1) == PALETTE_FLOOR
    assert centre(8, 12) == PALETTE_GOAL
    assert centre(3, 3) == PALETTE_BOX
    assert centre(2, 3) == PALETTE_AGENT
    assert tuple(frame[2 * s, 3 * s]) == AGENT_OUTLINE
    # the outline runs around the 2x2 footprint only: the seam between a box's cells stays box blue
    assert tuple(frame[3 * s + s // 2, 4 * s - 1]) == PALETTE_BOX
    assert tuple(frame[3 * s + s // 2, 3 * s]) == BOX_OUTLINE


def test_default_cell_size_keeps_large_maps_under_the_limit() -> None:
    assert default_cell_size(300, 300) * 300 <= MAX_SIDE_PX
    assert default_cell_size(100, 300) == default_cell_size(300, 300)
    assert default_cell_size(30, 30) * 30 <= MAX_SIDE_PX
    assert default_cell_size(30, 30) > default_cell_size(300, 300)
    assert default_cell_size(5000, 5000) >= 2


def _line_layout() -> Layout:
    walls = np.zeros((7, 14), dtype=bool)
    walls[0] = walls[-1] = walls[:, 0] = walls[:, -1] = True
    return Layout(walls=walls, goals=np.array([[5, 12]]), n_agents=3, n_boxes=1)


def _red(frame: np.ndarray) -> np.ndarray:
    return np.all(frame == np.array(GROUP_LINE, dtype=np.uint8), axis=-1)


def test_group_lines_and_arrow_direction() -> None:
    lay = _line_layout()
    s = 20
    agents = np.array([[3, 2], [3, 10], [1, 6]])
    boxes = np.array([[4, 5]])
    sigma = np.array([0.9, 0.3, 0.5])
    # agents 0 and 1 form a group with 0 deciding first; agent 2 is alone
    forward = render_state(lay, agents, boxes, np.zeros(1, bool), (np.array([0, 0, 1]), np.array([0, 1, 0]), sigma), cell_size=s, show_sigma=False)
    backward = render_state(lay, agents, boxes, np.zeros(1, bool), (np.array([0, 0, 1]), np.array([1, 0, 0]), sigma), cell_size=s, show_sigma=False)
    alone = render_state(lay, agents, boxes, np.zeros(1, bool), (np.array([0, 1, 2]), np.zeros(3, int), sigma), cell_size=s, show_sigma=False)
    assert not _red(alone).any()
    row = 3 * s + s // 2
    red = _red(forward)
    assert red[row, 3 * s : 10 * s].all()  # the line joins the two members' centres
    assert not red[: 3 * s].any()  # nothing towards the lone agent
    # the arrowhead is a triangle whose base is behind its tip: more of it on the tail side
    mid = (2 * s + 10 * s + s) // 2
    off_line = red.copy()
    off_line[row - s // 10 - 1 : row + s // 10 + 2] = False
    fwd_tail, fwd_tip = off_line[:, mid - s : mid].sum(), off_line[:, mid : mid + s].sum()
    off_back = _red(backward)
    off_back[row - s // 10 - 1 : row + s // 10 + 2] = False
    back_tip, back_tail = off_back[:, mid - s : mid].sum(), off_back[:, mid : mid + s].sum()
    assert fwd_tail > fwd_tip
    assert back_tail > back_tip


def test_sigma_labels_are_drawn_above_agents() -> None:
    lay = _line_layout()
    s = 24
    agents = np.array([[3, 2], [3, 10], [5, 6]])
    groups = (np.array([0, 0, 1]), np.array([0, 1, 0]), np.array([0.25, 0.5, 0.75]))
    with_text = render_state(lay, agents, np.array([[1, 5]]), np.zeros(1, bool), groups, cell_size=s, show_sigma=True)
    without = render_state(lay, agents, np.array([[1, 5]]), np.zeros(1, bool), groups, cell_size=s, show_sigma=False)
    changed = np.any(with_text != without, axis=-1)
    for r, c in agents:
        above = changed[(r - 1) * s : r * s, c * s : (c + 1) * s]
        assert above.sum() > 10, f"no label above agent at {(r, c)}"
    dark = np.all(with_text < 80, axis=-1) & changed
    assert dark.sum() > 30  # black digits, not just the white stroke


def test_caption_adds_a_strip(layout: Layout) -> None:
    plain = render_state(layout, layout.agents, layout.boxes, np.zeros(2, bool), cell_size=8)
    captioned = render_state(layout, layout.agents, layout.boxes, np.zeros(2, bool), cell_size=8, caption="step 7")
    assert captioned.shape[1] == plain.shape[1] and captioned.shape[0] > plain.shape[0]
    np.testing.assert_array_equal(captioned[: plain.shape[0]], plain)
    assert (captioned[plain.shape[0] :] < 128).any()


@pytest.mark.parametrize(
    ("agents", "boxes", "delivered", "groups", "message"),
    [
        (np.array([[0, 40]]), np.array([[3, 3]]), np.zeros(1, bool), None, "outside"),
        (np.array([[1, 1, 1]]), np.array([[3, 3]]), np.zeros(1, bool), None, "agent_pos"),
        (np.array([[1, 1]]), np.array([[11, 12]]), np.zeros(1, bool), None, "footprint"),
        (np.array([[1, 1]]), np.array([[3, 3]]), np.zeros(2, bool), None, "delivered"),
        (np.array([[1, 1]]), np.array([[3, 3]]), np.zeros(1, bool), (np.zeros(2), np.zeros(1), np.zeros(1)), "group_id"),
        (np.array([[1, 1]]), np.array([[3, 3]]), np.zeros(1, bool), (np.zeros(1), np.zeros(1)), "triple"),
    ],
)
def test_bad_state_is_rejected(layout: Layout, agents, boxes, delivered, groups, message: str) -> None:
    with pytest.raises(BoxPushError, match=message):
        render_state(layout, agents, boxes, delivered, groups)


def test_png_round_trip_is_atomic(layout: Layout, tmp_path: Path) -> None:
    frame = render_state(layout, layout.agents, layout.boxes, np.zeros(2, bool), cell_size=6)
    out = save_png(frame, tmp_path / "frame.png")
    with Image.open(out) as im:
        assert im.format == "PNG"
        np.testing.assert_array_equal(np.asarray(im.convert("RGB")), frame)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frame.png"]  # no temp file left behind


def test_gif_keeps_one_frame_per_distinct_input(layout: Layout, tmp_path: Path) -> None:
    frames = [
        render_state(layout, layout.agents, layout.boxes, np.zeros(2, bool), cell_size=6, caption=f"step {t}")
        for t in range(4)
    ]
    out = save_gif(frames, tmp_path / "run.gif", fps=10)
    with Image.open(out) as im:
        assert im.format == "GIF" and im.n_frames == 4 and im.size == (frames[0].shape[1], frames[0].shape[0])
        assert im.info["duration"] == 100
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.gif"]


def test_file_errors(layout: Layout, tmp_path: Path) -> None:
    frame = render_state(layout, layout.agents, layout.boxes, np.zeros(2, bool), cell_size=4)
    with pytest.raises(BoxPushError, match="does not exist"):
        save_png(frame, tmp_path / "missing" / "frame.png")
    with pytest.raises(BoxPushError, match="at least one frame"):
        save_gif([], tmp_path / "a.gif")
    with pytest.raises(BoxPushError, match="fps"):
        save_gif([frame], tmp_path / "a.gif", fps=0)
    with pytest.raises(BoxPushError, match="same size"):
        save_gif([frame, frame[:-4]], tmp_path / "a.gif")
    with pytest.raises(BoxPushError, match="uint8"):
        save_png(frame.astype(np.float32), tmp_path / "a.png")


def test_all_boxes_delivered_draws_none(layout: Layout) -> None:
    frame = render_state(layout, layout.agents, layout.boxes, np.ones(2, bool), cell_size=5)
    np.testing.assert_array_equal(frame, reference_render(layout, layout.agents, layout.boxes, np.ones(2, bool), 5))
    assert not np.all(frame == np.array(PALETTE_BOX, dtype=np.uint8), axis=-1).any()
