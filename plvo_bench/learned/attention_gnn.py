"""Attentional graph neural network (paper Sec. III-B, SuperGlue-style).

Layers alternate self-attention (messages from the same image) and cross-attention
(messages from the other image). Each layer: multi-head attention message m, update
x <- x + MLP([x || m]). The final projection h = W x + b gives the matching descriptors
(paper Eq. 2).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .encoder import mlp


class MultiHeadAttention(nn.Module):
    def __init__(self, dim: int, heads: int):
        super().__init__()
        if dim % heads:
            raise ValueError(f"gnn: dim {dim} must be divisible by heads {heads}")
        self.heads = heads
        self.q, self.k, self.v = (nn.Linear(dim, dim) for _ in range(3))
        self.merge = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor, source: torch.Tensor) -> torch.Tensor:
        B, N, D = x.shape

        def split(t: torch.Tensor) -> torch.Tensor:
            return t.view(B, -1, self.heads, D // self.heads).transpose(1, 2)

        out = F.scaled_dot_product_attention(split(self.q(x)), split(self.k(source)), split(self.v(source)))
        return self.merge(out.transpose(1, 2).reshape(B, N, D))


class PropagationLayer(nn.Module):
    def __init__(self, dim: int, heads: int, identity_init: bool = False):
        super().__init__()
        self.attn = MultiHeadAttention(dim, heads)
        self.mlp = mlp([2 * dim, 2 * dim, dim])
        nn.init.constant_(self.mlp[-1].bias, 0.0)
        if identity_init:  # the residual update starts at zero: the layer starts as identity
            nn.init.zeros_(self.mlp[-1].weight)

    def forward(self, x: torch.Tensor, source: torch.Tensor) -> torch.Tensor:
        message = self.attn(x, source)
        return x + self.mlp(torch.cat([x, message], dim=-1))


class AttentionalGNN(nn.Module):
    """``layer_types`` e.g. ['self', 'cross', 'self', 'cross']. ``identity_init``: every
    residual update starts at zero and the final projection at the identity, so the
    untrained network passes the input descriptors through unchanged."""

    def __init__(self, dim: int, heads: int, layer_types: list[str], identity_init: bool = False):
        super().__init__()
        bad = [t for t in layer_types if t not in ("self", "cross")]
        if bad:
            raise ValueError(f"gnn: layer types must be 'self' or 'cross', got {bad}")
        self.layer_types = list(layer_types)
        self.layers = nn.ModuleList(PropagationLayer(dim, heads, identity_init) for _ in layer_types)
        self.final_proj = nn.Linear(dim, dim)
        if identity_init:
            nn.init.eye_(self.final_proj.weight)
            nn.init.zeros_(self.final_proj.bias)

    def forward(self, x0: torch.Tensor, x1: torch.Tensor, start: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
        """``start``: the first layer to run (the inputs are the states after the earlier
        ones, e.g. a cached first self layer, see GlueMatcher)."""
        for kind, layer in list(zip(self.layer_types, self.layers))[start:]:
            s0, s1 = (x0, x1) if kind == "self" else (x1, x0)
            # Both images update from the same (previous) state: symmetric in A and B.
            x0, x1 = layer(x0, s0), layer(x1, s1)
        return self.final_proj(x0), self.final_proj(x1)
