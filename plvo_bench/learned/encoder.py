"""Keypoint encoder (paper Eq. 1): y = d + MLP([u, v, c]).

Positions are centred and divided by 0.7 * max(W, H) (SuperGlue's normalisation) so the
encoder sees resolution-independent inputs; c is the detector confidence.
"""

from __future__ import annotations

import torch
from torch import nn


def mlp(channels: list[int], norm: bool = True) -> nn.Sequential:
    """Linear layers with LayerNorm + ReLU between them (none after the last).

    LayerNorm is per point, so the network stays permutation-equivariant and works with
    a batch of one pair (BatchNorm would not).
    """
    layers: list[nn.Module] = []
    for i in range(1, len(channels)):
        layers.append(nn.Linear(channels[i - 1], channels[i]))
        if i < len(channels) - 1:
            if norm:
                layers.append(nn.LayerNorm(channels[i]))
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def normalize_keypoints(kpts: torch.Tensor, image_size: torch.Tensor) -> torch.Tensor:
    """(B, N, 2) pixels, image_size (B, 2) as (W, H) -> centred, scaled by 0.7 max side."""
    size = image_size.to(kpts).view(-1, 1, 2)
    centre = (size - 1.0) / 2.0  # pixel-centre convention: the image spans [-0.5, W - 0.5]
    scale = 0.7 * size.max(dim=-1, keepdim=True).values
    return (kpts - centre) / scale


class KeypointEncoder(nn.Module):
    def __init__(self, dim: int, hidden: list[int], zero_init: bool = False):
        super().__init__()
        self.mlp = mlp([3, *hidden, dim])
        nn.init.constant_(self.mlp[-1].bias, 0.0)  # start as y = d + (linear in p)
        if zero_init:  # start as y = d: the position term grows only as far as it helps
            nn.init.zeros_(self.mlp[-1].weight)

    def forward(self, kpts_norm: torch.Tensor, scores: torch.Tensor) -> torch.Tensor:
        """kpts_norm (B, N, 2), scores (B, N) -> (B, N, dim) position embedding."""
        return self.mlp(torch.cat([kpts_norm, scores.unsqueeze(-1)], dim=-1))
