"""Drawing the box-pushing world: RGB frames, PNG and GIF files, the group overlay.

The style follows the paper's figures 4 and 5: white floor with a faint grid,
dark grey walls, green goal cells, blue 2x2 boxes, light-blue agent cells with
a darker outline. The optional group overlay draws a red line between
consecutive members of a group (in decision order), an arrowhead on each line
pointing from member m to member m+1, and each agent's affect score sigma.

The base picture is built with numpy alone: a tile-index grid of one entry per
cell (floor, wall, goal, each of a box's four cells, agent) is expanded to
pixels in one gather of small precomputed s x s tiles (a Kronecker product of
the index grid with the tile set), about 10 ms for 1800 x 1800 pixels. Pillow
only draws the overlay (lines, arrowheads, text) and writes the files.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import IO

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from common.atomic import atomic_write
from env_server.constants import BOX_SIZE
from env_server.errors import BoxPushError
from env_server.layout import Layout

MAX_SIDE_PX = 1800
"""The adaptive cell size keeps the longer side of a frame at most this many pixels."""
MAX_CELL_PX = 32
"""Upper bound of the adaptive cell size (small maps would otherwise get huge cells)."""
MIN_SIGMA_CELL_PX = 14
"""Below this cell size the sigma labels would be unreadable clutter; they are left out by default."""

PALETTE_FLOOR = (255, 255, 255)
PALETTE_WALL = (64, 64, 64)
PALETTE_GOAL = (96, 190, 96)
PALETTE_BOX = (45, 95, 200)
PALETTE_AGENT = (160, 205, 250)
GRID_SHADE = 0.86
"""Floor and goal pixels on a cell's top/left edge are darkened by this factor: the faint grid."""
BOX_OUTLINE = (20, 45, 120)
AGENT_OUTLINE = (30, 90, 170)
GROUP_LINE = (220, 30, 30)
TEXT = (0, 0, 0)
TEXT_STROKE = (255, 255, 255)

_BOX_ROWS = np.repeat(np.arange(BOX_SIZE), BOX_SIZE)
"""Row offset of each of a box's cells from its anchor, cells in reading order."""
_BOX_COLS = np.tile(np.arange(BOX_SIZE), BOX_SIZE)
"""Column offset of each of a box's cells from its anchor."""

# Tile indices of the cell grid: one s x s pixel tile each (``_tiles``). A box has one tile per cell
# (BOX .. BOX + 3, its cells in reading order) since each shows a different part of the outline.
FLOOR, WALL, GOAL = 0, 1, 2
BOX = 3
AGENT = BOX + BOX_SIZE * BOX_SIZE

GroupTriple = tuple[np.ndarray, np.ndarray, np.ndarray]
"""(group_id int [N], order int [N], sigma float [N]): order 0 is the group's first decider."""


def default_cell_size(height: int, width: int) -> int:
    """Pixels per cell: as large as fits ``MAX_SIDE_PX``, between 2 and ``MAX_CELL_PX``."""
    return int(max(2, min(MAX_CELL_PX, MAX_SIDE_PX // max(height, width))))


def render_state(
    layout: Layout,
    agent_pos: np.ndarray,
    box_pos: np.ndarray,
    delivered: np.ndarray,
    groups: GroupTriple | None = None,
    *,
    cell_size: int | None = None,
    show_sigma: bool | None = None,
    caption: str | None = None,
) -> np.ndarray:
    """Draw one state of the world.

    agent_pos: int [N, 2] agent cells (row, col); box_pos: int [M, 2] box
    anchors; delivered: bool [M] (delivered boxes are not drawn).
    groups: optional (group_id [N], order [N], sigma [N]) overlay.
    cell_size: pixels per cell, default ``default_cell_size``.
    show_sigma: print sigma beside each agent; default when cells have at
    least ``MIN_SIGMA_CELL_PX`` pixels.
    caption: optional line of text in a white strip under the map.
    Returns uint8 [H*s, W*s, 3] (plus the caption strip's rows).
    """
    agent_pos, box_pos, delivered = _check_state(layout, agent_pos, box_pos, delivered)
    s = default_cell_size(layout.height, layout.width) if cell_size is None else int(cell_size)
    if s < 1:
        raise BoxPushError(f"cell_size must be at least 1 pixel, got {cell_size}")

    frame = _base_frame(layout, agent_pos, box_pos[~delivered], s)
    if groups is None and caption is None:
        return frame
    image = Image.fromarray(frame)
    if groups is not None:
        group_id, order, sigma = _check_groups(groups, len(agent_pos))
        if show_sigma is None:
            show_sigma = s >= MIN_SIGMA_CELL_PX
        _draw_groups(image, agent_pos, group_id, order, sigma, s, show_sigma)
    if caption is not None:
        image = _with_caption(image, caption)
    return np.asarray(image, dtype=np.uint8).copy()


def save_png(frame: np.ndarray, path: str | Path) -> Path:
    """Write one RGB uint8 [H, W, 3] frame as PNG (atomically: temp file, then rename)."""
    image = Image.fromarray(_check_frame(frame, 0))
    return _atomic_save(Path(path), lambda fp: image.save(fp, format="PNG"))


def save_gif(frames: Sequence[np.ndarray], path: str | Path, fps: float = 5.0) -> Path:
    """Write RGB uint8 frames as a looping GIF (atomically: temp file, then rename).

    Pillow merges consecutive frames that are pixel-identical into one longer
    frame (the timing is kept); captions that differ per frame (a step
    counter) keep one GIF frame per input frame.
    """
    if len(frames) == 0:
        raise BoxPushError("save_gif needs at least one frame")
    if not fps > 0:
        raise BoxPushError(f"fps must be positive, got {fps}")
    images = [Image.fromarray(_check_frame(f, i)) for i, f in enumerate(frames)]
    if len({im.size for im in images}) != 1:
        raise BoxPushError("save_gif frames must all have the same size")
    duration_ms = 10 * max(2, round(100.0 / fps))  # GIF timing is in 1/100 s; browsers clamp below 20 ms
    return _atomic_save(
        Path(path),
        lambda fp: images[0].save(
            fp, format="GIF", save_all=True, append_images=images[1:], duration=duration_ms, loop=0
        ),
    )


def _check_state(
    layout: Layout, agent_pos: np.ndarray, box_pos: np.ndarray, delivered: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    agent_pos = np.asarray(agent_pos)
    box_pos = np.asarray(box_pos)
    delivered = np.asarray(delivered)
    if agent_pos.ndim != 2 or agent_pos.shape[1] != 2:
        raise BoxPushError(f"agent_pos must have shape (N, 2), got {agent_pos.shape}")
    if box_pos.ndim != 2 or box_pos.shape[1] != 2:
        raise BoxPushError(f"box_pos must have shape (M, 2), got {box_pos.shape}")
    if delivered.shape != (len(box_pos),):
        raise BoxPushError(f"delivered must have shape ({len(box_pos)},), got {delivered.shape}")
    h, w = layout.height, layout.width
    agent_pos = agent_pos.astype(np.int64)
    box_pos = box_pos.astype(np.int64)
    delivered = delivered.astype(bool)
    outside = np.flatnonzero(((agent_pos < 0) | (agent_pos >= (h, w))).any(axis=1))
    if len(outside):
        i = int(outside[0])
        raise BoxPushError(f"agent {i} at {tuple(agent_pos[i].tolist())} lies outside the {h}x{w} map")
    outside = np.flatnonzero(((box_pos < 0) | (box_pos + BOX_SIZE > (h, w))).any(axis=1) & ~delivered)
    if len(outside):
        b = int(outside[0])
        raise BoxPushError(f"box {b} at anchor {tuple(box_pos[b].tolist())} has its 2x2 footprint outside the {h}x{w} map")
    return agent_pos, box_pos, delivered


def _check_groups(groups: GroupTriple, n_agents: int) -> GroupTriple:
    if len(groups) != 3:
        raise BoxPushError("groups must be a (group_id, order, sigma) triple of arrays")
    group_id, order, sigma = (np.asarray(a) for a in groups)
    for name, arr in (("group_id", group_id), ("order", order), ("sigma", sigma)):
        if arr.shape != (n_agents,):
            raise BoxPushError(f"groups.{name} must have shape ({n_agents},), got {arr.shape}")
    return group_id.astype(np.int64), order.astype(np.int64), sigma.astype(np.float64)


def _check_frame(frame: np.ndarray, index: int) -> np.ndarray:
    frame = np.asarray(frame)
    if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
        raise BoxPushError(f"frame {index} must be a uint8 array of shape (H, W, 3), got {frame.dtype} {frame.shape}")
    return frame


def _base_frame(layout: Layout, agent_pos: np.ndarray, live_boxes: np.ndarray, s: int) -> np.ndarray:
    """The picture without overlay: uint8 [H*s, W*s, 3]. live_boxes: int [M', 2] anchors of undelivered boxes."""
    h, w = layout.height, layout.width
    kind = np.full((h, w), FLOOR, dtype=np.uint8)  # tile index per cell, later layers on top
    kind[layout.goals[:, 0], layout.goals[:, 1]] = GOAL
    kind[layout.walls] = WALL
    # each of a box's cells has its own tile: the outline runs around the footprint, not each cell
    kind[live_boxes[:, :1] + _BOX_ROWS, live_boxes[:, 1:] + _BOX_COLS] = BOX + np.arange(BOX_SIZE * BOX_SIZE)
    kind[agent_pos[:, 0], agent_pos[:, 1]] = AGENT
    tiles = _tiles(s)  # [K, s, s, 3]
    # [H, W, s, s, 3] -> [H, s, W, s, 3] -> pixels: cell (r, c) becomes the block at (r*s, c*s)
    return np.take(tiles, kind, axis=0).transpose(0, 2, 1, 3, 4).reshape(h * s, w * s, 3)


@functools.lru_cache(maxsize=8)
def _tiles(s: int) -> np.ndarray:
    """uint8 [K, s, s, 3]: the s x s pixel tile of every tile index (read-only, cached per size)."""
    top, bottom, left, right = _side_patterns(s, max(1, s // 8))
    tiles = np.empty((AGENT + 1, s, s, 3), dtype=np.uint8)
    grid = np.zeros((s, s), dtype=bool)
    if s >= 4:  # below 4 px a grid line would take a quarter of every cell
        grid[0, :] = True
        grid[:, 0] = True
    tiles[WALL] = PALETTE_WALL
    for index, colour in ((FLOOR, PALETTE_FLOOR), (GOAL, PALETTE_GOAL)):
        tiles[index] = colour
        tiles[index][grid] = (np.array(colour) * GRID_SHADE).astype(np.uint8)
    for k in range(BOX_SIZE * BOX_SIZE):
        dr, dc = _BOX_ROWS[k], _BOX_COLS[k]
        band = (top & (dr == 0)) | (bottom & (dr == BOX_SIZE - 1)) | (left & (dc == 0)) | (right & (dc == BOX_SIZE - 1))
        tiles[BOX + k] = PALETTE_BOX
        tiles[BOX + k][band] = BOX_OUTLINE
    tiles[AGENT] = PALETTE_AGENT
    tiles[AGENT][top | bottom | left | right] = AGENT_OUTLINE
    tiles.setflags(write=False)
    return tiles


def _side_patterns(s: int, thick: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """bool [s, s] pixel masks of a cell's top, bottom, left and right border bands."""
    patterns = np.zeros((4, s, s), dtype=bool)
    patterns[0, :thick, :] = True
    patterns[1, s - thick :, :] = True
    patterns[2, :, :thick] = True
    patterns[3, :, s - thick :] = True
    return patterns[0], patterns[1], patterns[2], patterns[3]


def _draw_groups(
    image: Image.Image,
    agent_pos: np.ndarray,
    group_id: np.ndarray,
    order: np.ndarray,
    sigma: np.ndarray,
    s: int,
    show_sigma: bool,
) -> None:
    draw = ImageDraw.Draw(image)
    centre = agent_pos[:, ::-1].astype(np.float64) * s + s / 2.0  # [N, 2] pixel (x, y)
    ranked = np.lexsort((np.arange(len(order)), order, group_id))  # group by group, decision order inside
    same = group_id[ranked[:-1]] == group_id[ranked[1:]]
    starts, ends = ranked[:-1][same], ranked[1:][same]  # member m -> member m+1
    width = max(1, s // 10)
    head = max(4.0, 0.5 * s)
    for a, b in zip(starts, ends):
        p, q = centre[a], centre[b]
        draw.line([tuple(p), tuple(q)], fill=GROUP_LINE, width=width)
        direction = q - p
        length = float(np.hypot(*direction))
        if length == 0.0:
            continue
        u = direction / length
        normal = np.array([-u[1], u[0]])
        tip = (p + q) / 2.0 + u * head / 2.0  # arrowhead mid-line, so it never hides an agent
        base = tip - u * head
        draw.polygon(
            [tuple(tip), tuple(base + normal * head / 2.0), tuple(base - normal * head / 2.0)], fill=GROUP_LINE
        )
    if not show_sigma:
        return
    font = _label_font(s)
    for (x, y), value in zip(centre, sigma):
        # centred just above the agent's cell: side-by-side pushers keep apart labels
        draw.text(
            (x, y - s / 2.0),
            f"{value:.2f}",
            anchor="ms",
            fill=TEXT,
            font=font,
            stroke_width=1,
            stroke_fill=TEXT_STROKE,
        )


def _label_font(s: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    """The largest default font (at least 7 px) whose "0.00" fits in one cell."""
    size = max(7, int(0.5 * s))
    font = ImageFont.load_default(size=size)
    while size > 7 and font.getlength("0.00") > s - 3:
        size -= 1
        font = ImageFont.load_default(size=size)
    return font


def _with_caption(image: Image.Image, caption: str) -> Image.Image:
    size = max(10, min(18, image.width // 40))
    font = ImageFont.load_default(size=size)
    strip = size + 8
    out = Image.new("RGB", (image.width, image.height + strip), (255, 255, 255))
    out.paste(image, (0, 0))
    ImageDraw.Draw(out).text((4, image.height + 4), caption, fill=TEXT, font=font)
    return out


def _atomic_save(path: Path, write: Callable[[IO[bytes]], None]) -> Path:
    """Write via ``write(file_object)`` with ``common.atomic``; a missing directory is an error here
    (an image goes where its caller pointed, not into a directory made up on the way)."""
    directory = path.parent if str(path.parent) else Path(".")
    if not directory.is_dir():
        raise BoxPushError(f"cannot write {str(path)!r}: directory {str(directory)!r} does not exist")
    return atomic_write(path, write, mode=0o644)  # mkstemp makes 0600 files; an image is meant to be shared
