"""Observation encoder (DESIGN.md 3.1): a CNN per observation map fused by graph attention -> f_i in R^d.

An observation is 3 + 2x channels of an 11x11 window: the environment map
(walls, other agents, goals) and x box maps of 2 channels each (footprint,
best next anchor). The environment map has its own CNN; the x box maps share
one CNN, run as one batch over all B*x maps. The x + 1 map vectors are the
nodes of a complete graph (empty box slots masked out); one multi-head GAT
layer fuses them, read out at the environment node (the agent's own node).

Cost: the window is zero-padded to 12x12 and both convolutions are 2x2 with
stride 2 (12x12 -> 6x6 -> 3x3), so an environment map costs about 30k and a
box map about 9k multiply-adds with the default channels; the CNN is still
the largest part of one forward pass, hence the lean layout below.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from env_server.constants import WINDOW
from learner.config import ConfigError, ModelConfig

ENV_CHANNELS = 3
"""Channels of the environment map: walls, other agents, goals."""
BOX_CHANNELS = 2
"""Channels of one box map: footprint, best next anchor."""


PATCH_SIDE = 12
"""The 11x11 window is zero-padded (bottom row, right column) to 12x12 = (2*2*3)^2 for two 2x2 stride-2 layers."""


def patch_index(channels: list[int], total_channels: int) -> torch.Tensor:
    """Gather index int64 [len(channels) * 144] from a flat map stack into the patch layout.

    The source is a stack of ``total_channels`` 11x11 maps flattened to
    [total_channels * 121] followed by one zero (index total_channels * 121,
    the zero padding to 12x12). Output element [I, J, a, b', c, r, s] (row-major
    over [3, 3, 2, 2, len(channels), 2, 2]) is input channel ``channels[c]`` at row
    4I + 2a + r, column 4J + 2b' + s: the 2x2 input patch of first-layer cell
    (2I + a, 2J + b'). One gather then makes both stride-2 layers plain matmuls
    over contiguous last axes, with a free reshape between them.
    """
    zero = total_channels * WINDOW * WINDOW
    source = torch.full((len(channels), PATCH_SIDE, PATCH_SIDE), zero, dtype=torch.long)
    for c, channel in enumerate(channels):
        source[c, :WINDOW, :WINDOW] = torch.arange(WINDOW * WINDOW).view(WINDOW, WINDOW) + channel * WINDOW * WINDOW
    x = source.view(len(channels), 3, 2, 2, 3, 2, 2)  # [c, I, a, r, J, b', s]
    return x.permute(1, 4, 2, 5, 0, 3, 6).reshape(-1)  # [I, J, a, b', c, r, s]


def gather_patches(maps: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """maps [B, C, 11, 11] (any dtype) -> [B, len(index)] by :func:`patch_index` (with the zero padding)."""
    flat = F.pad(maps.reshape(maps.shape[0], -1), (0, 1))  # [B, C*121 + 1], last = 0
    return flat.index_select(1, index)


def patchify(maps: torch.Tensor) -> torch.Tensor:
    """Maps [P, c, 11, 11] -> 2x2-of-2x2 patches [P, 3, 3, 2, 2, 4c] (see :func:`patch_index`)."""
    c = maps.shape[1]
    return gather_patches(maps, patch_index(list(range(c)), c).to(maps.device)).view(-1, 3, 3, 2, 2, 4 * c)


class MapCNN(nn.Module):
    """Two 2x2 stride-2 convolutions and a linear layer over one map kind: [B, c, 11, 11] -> [B, d].

    Exactly ``Conv2d(c, c1, 2, stride=2)`` on the zero-padded 12x12 map, ReLU,
    ``Conv2d(c1, c2, 2, stride=2)``, ReLU, ``Linear(9 c2, d)``; the
    convolutions run as matmuls on :func:`patchify`'d input because oneDNN's
    convolutions are slow at these tiny channel counts and maps (measured:
    about 2x faster forward + backward).
    """

    def __init__(self, in_channels: int, channels: tuple[int, int], dim: int) -> None:
        super().__init__()
        c1, c2 = channels
        self.in_channels = in_channels
        self.conv1 = nn.Linear(4 * in_channels, c1)  # weight [c1, (c, r, s)] = Conv2d weight flattened
        self.conv2 = nn.Linear(4 * c1, c2)  # weight [c2, (a, b', c1)]
        self.proj = nn.Linear(9 * c2, dim)

    def forward_patches(self, patches: torch.Tensor) -> torch.Tensor:
        """patches [B, 3, 3, 2, 2, 4c] (float) -> [B, d]."""
        b = patches.shape[0]
        x = F.relu(self.conv1(patches))  # [B, 3, 3, 2, 2, c1]
        x = F.relu(self.conv2(x.reshape(b, 3, 3, -1)))  # [B, 3, 3, c2]
        return self.proj(x.reshape(b, -1))

    def forward(self, maps: torch.Tensor) -> torch.Tensor:
        return self.forward_patches(patchify(maps).to(self.proj.weight.dtype))


class GATFusion(nn.Module):
    """One multi-head graph attention layer (Velickovic et al.) over the x + 1 map nodes, read at node 0.

    The graph is complete over the valid nodes (empty box slots masked out);
    the agent's code is the layer's output at node 0, the environment map
    (always valid): e_0j = LeakyReLU(a_dst . W h_0 + a_src . W h_j) per head,
    alpha = softmax over valid j (0 included), h'_0 = ELU(sum_j alpha_0j W h_j),
    f = LayerNorm(h_0 + W_o h'_0). Only node 0's output is read, so only its
    attention row is computed.
    """

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.head_dim = dim // heads
        self.w = nn.Linear(dim, dim, bias=False)
        self.a_src = nn.Parameter(torch.randn(heads, self.head_dim) / self.head_dim**0.5)
        self.a_dst = nn.Parameter(torch.randn(heads, self.head_dim) / self.head_dim**0.5)
        self.readout = nn.Linear(dim, dim)
        self.norm = nn.LayerNorm(dim)

    def forward(self, nodes: torch.Tensor, node_mask: torch.Tensor) -> torch.Tensor:
        """nodes [B, n, d], node_mask bool [B, n] (node 0 always valid) -> [B, d]."""
        b, n, d = nodes.shape
        wh = self.w(nodes).view(b, n, self.heads, self.head_dim)  # [B, n, h, d/h]
        s_src = (wh * self.a_src).sum(-1)  # [B, n, h]
        s_dst = (wh[:, 0] * self.a_dst).sum(-1)  # [B, h]
        logits = F.leaky_relu(s_src + s_dst[:, None], 0.2).masked_fill(~node_mask[..., None], float("-inf"))
        alpha = torch.softmax(logits, dim=1)  # [B, n, h]: attention of node 0 over the nodes
        fused = F.elu((alpha[..., None] * wh).sum(1))  # [B, h, d/h]
        return self.norm(nodes[:, 0] + self.readout(fused.reshape(b, d)))


class ObsEncoder(nn.Module):
    """grid uint8/float [B, 3 + 2x, 11, 11], box_mask bool [B, x] -> codes f [B, d]."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.obs_boxes = config.obs_boxes
        self.env_cnn = MapCNN(ENV_CHANNELS, config.env_cnn_channels, config.embed_dim)
        self.box_cnn = MapCNN(BOX_CHANNELS, config.box_cnn_channels, config.embed_dim)
        self.fusion = GATFusion(config.embed_dim, config.num_heads)
        # Gather index of the whole grid: environment patches, then box 0, 1, ... patches.
        channels = ENV_CHANNELS + BOX_CHANNELS * config.obs_boxes
        parts = [patch_index(list(range(ENV_CHANNELS)), channels)]
        for j in range(config.obs_boxes):
            first = ENV_CHANNELS + BOX_CHANNELS * j
            parts.append(patch_index(list(range(first, first + BOX_CHANNELS)), channels))
        self.register_buffer("grid_patch_index", torch.cat(parts), persistent=False)

    def patches(self, grid: torch.Tensor) -> torch.Tensor:
        """The weight-free first step of :meth:`forward`: grid [B, C, 11, 11] -> patch gather uint8 [B, 144 C].

        The learner makes it once per trajectory batch and encodes every pass over that batch from it
        (:meth:`encode`): the gather costs as much as the first convolution and depends on no weight."""
        self._check_grid(grid)
        return gather_patches(grid, self.grid_patch_index)

    def map_codes(self, patches: torch.Tensor) -> torch.Tensor:
        """One vector per map: patches [B, 144 C] -> nodes [B, x+1, d] (environment map first)."""
        b, x = patches.shape[0], self.obs_boxes
        # Straight from uint8 to the dtype the matmuls run in (bf16 under autocast), one part at a time: each
        # conversion then writes a contiguous block, with no float32 copy for autocast to cast again and no
        # reshape copy of a column slice (together a fifth of a bf16 update: docs/PERFORMANCE.md).
        device = patches.device.type
        dtype = torch.get_autocast_dtype(device) if torch.is_autocast_enabled(device) else self.env_cnn.proj.weight.dtype
        env_size = 144 * ENV_CHANNELS
        env_patches = patches[:, :env_size].to(dtype).reshape(b, 3, 3, 2, 2, 4 * ENV_CHANNELS)
        env_code = self.env_cnn.forward_patches(env_patches)
        box_patches = patches[:, env_size:].to(dtype).reshape(b * x, 3, 3, 2, 2, 4 * BOX_CHANNELS)
        box_code = self.box_cnn.forward_patches(box_patches).view(b, x, -1)  # [B, x, d]
        return torch.cat([env_code[:, None], box_code], dim=1)

    def _check_grid(self, grid: torch.Tensor) -> None:
        x = self.obs_boxes
        if grid.ndim != 4 or grid.shape[1] != ENV_CHANNELS + BOX_CHANNELS * x or grid.shape[2:] != (WINDOW, WINDOW):
            raise ConfigError(
                f"observation grid has shape {tuple(grid.shape)}; expected [B, {ENV_CHANNELS + BOX_CHANNELS * x}, "
                f"{WINDOW}, {WINDOW}] for obs_boxes={x}"
            )

    def encode(self, patches: torch.Tensor, box_mask: torch.Tensor) -> torch.Tensor:
        """Codes f [B, d] from the patch gather [B, 144 C] of :meth:`patches` and box_mask bool [B, x]."""
        b, x = patches.shape[0], self.obs_boxes
        if box_mask.shape != (b, x):
            raise ConfigError(f"box_mask has shape {tuple(box_mask.shape)}; expected {(b, x)}")
        nodes = self.map_codes(patches)  # [B, x+1, d]
        node_mask = torch.cat([torch.ones_like(box_mask[:, :1]), box_mask], dim=1).bool()  # [B, x+1]
        return self.fusion(nodes, node_mask)

    def forward(self, grid: torch.Tensor, box_mask: torch.Tensor) -> torch.Tensor:
        return self.encode(self.patches(grid), box_mask)
