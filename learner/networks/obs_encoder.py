"""Observation encoder (DESIGN.md 3.1): a CNN per observation map fused by graph attention -> f_i in R^d.

An observation is 3 + 2x channels of an 11x11 window: the environment map
(walls, other agents, goals) and x box maps of 2 channels each (footprint,
best next anchor). The environment map has its own CNN; the x box maps share
one CNN, run as a single batched convolution over all B*x maps. The x + 1 map
vectors are the nodes of a complete graph (empty box slots masked out); one
multi-head GAT layer fuses them, and the agent's code is read out from the
environment node plus the mean of the valid nodes.

Cost: both convolutions have stride 2 (11x11 -> 6x6 -> 3x3), so one map costs
about 60k multiply-adds with the default (16, 32) channels; the CNN is the
largest part of one forward pass.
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


def _conv_out(size: int) -> int:
    # Side after a 3x3 convolution with stride 2 and padding 1.
    return (size + 1) // 2


class MapCNN(nn.Module):
    """Two 3x3 stride-2 convolutions and a linear layer: [B, c, 11, 11] -> [B, d]."""

    def __init__(self, in_channels: int, channels: tuple[int, int], dim: int) -> None:
        super().__init__()
        c1, c2 = channels
        side = _conv_out(_conv_out(WINDOW))
        self.conv1 = nn.Conv2d(in_channels, c1, 3, stride=2, padding=1)
        self.conv2 = nn.Conv2d(c1, c2, 3, stride=2, padding=1)
        self.proj = nn.Linear(c2 * side * side, dim)

    def forward(self, maps: torch.Tensor) -> torch.Tensor:
        x = F.relu(self.conv1(maps))
        x = F.relu(self.conv2(x))
        return self.proj(x.flatten(1))


class GATFusion(nn.Module):
    """One multi-head graph attention layer (Velickovic et al.) over the x + 1 map nodes.

    e_ij = LeakyReLU(a_dst . W h_i + a_src . W h_j) per head, softmax over the
    valid j, h'_i = ELU(sum_j alpha_ij W h_j); readout from node 0 (the
    environment map, always valid) and the masked mean of all nodes.
    """

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.head_dim = dim // heads
        self.w = nn.Linear(dim, dim, bias=False)
        self.a_src = nn.Parameter(torch.randn(heads, self.head_dim) / self.head_dim**0.5)
        self.a_dst = nn.Parameter(torch.randn(heads, self.head_dim) / self.head_dim**0.5)
        self.readout = nn.Linear(2 * dim, dim)
        self.norm = nn.LayerNorm(dim)

    def forward(self, nodes: torch.Tensor, node_mask: torch.Tensor) -> torch.Tensor:
        """nodes [B, n, d], node_mask bool [B, n] (node 0 always valid) -> [B, d]."""
        b, n, d = nodes.shape
        wh = self.w(nodes).view(b, n, self.heads, self.head_dim)  # [B, n, h, d/h]
        s_dst = (wh * self.a_dst).sum(-1)  # [B, n, h]
        s_src = (wh * self.a_src).sum(-1)  # [B, n, h]
        logits = F.leaky_relu(s_dst.transpose(1, 2)[..., :, None] + s_src.transpose(1, 2)[..., None, :], 0.2)
        logits = logits.masked_fill(~node_mask[:, None, None, :], float("-inf"))  # [B, h, n, n]
        alpha = torch.softmax(logits, dim=-1)
        fused = F.elu(alpha @ wh.transpose(1, 2))  # [B, h, n, d/h]
        fused = fused.transpose(1, 2).reshape(b, n, d)  # [B, n, d]
        weight = node_mask.to(fused.dtype)[..., None]  # [B, n, 1]
        mean = (fused * weight).sum(1) / weight.sum(1)
        return self.norm(nodes[:, 0] + self.readout(torch.cat([fused[:, 0], mean], dim=-1)))


class ObsEncoder(nn.Module):
    """grid uint8/float [B, 3 + 2x, 11, 11], box_mask bool [B, x] -> codes f [B, d]."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.obs_boxes = config.obs_boxes
        self.env_cnn = MapCNN(ENV_CHANNELS, config.cnn_channels, config.embed_dim)
        self.box_cnn = MapCNN(BOX_CHANNELS, config.cnn_channels, config.embed_dim)
        self.fusion = GATFusion(config.embed_dim, config.num_heads)

    def forward(self, grid: torch.Tensor, box_mask: torch.Tensor) -> torch.Tensor:
        b, c = grid.shape[:2]
        x = self.obs_boxes
        if c != ENV_CHANNELS + BOX_CHANNELS * x or grid.shape[2:] != (WINDOW, WINDOW):
            raise ConfigError(
                f"observation grid has shape {tuple(grid.shape)}; expected [B, {ENV_CHANNELS + BOX_CHANNELS * x}, "
                f"{WINDOW}, {WINDOW}] for obs_boxes={x}"
            )
        if box_mask.shape != (b, x):
            raise ConfigError(f"box_mask has shape {tuple(box_mask.shape)}; expected {(b, x)}")
        maps = grid.to(self.env_cnn.proj.weight.dtype)
        env_code = self.env_cnn(maps[:, :ENV_CHANNELS])  # [B, d]
        box_maps = maps[:, ENV_CHANNELS:].reshape(b * x, BOX_CHANNELS, WINDOW, WINDOW)
        box_code = self.box_cnn(box_maps).view(b, x, -1)  # [B, x, d]
        nodes = torch.cat([env_code[:, None], box_code], dim=1)  # [B, x+1, d]
        node_mask = torch.cat([torch.ones_like(box_mask[:, :1]), box_mask], dim=1).bool()  # [B, x+1]
        return self.fusion(nodes, node_mask)
