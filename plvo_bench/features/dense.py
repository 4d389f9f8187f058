"""Dense-descriptor interface: describe arbitrary pixels (e.g. points sampled on lines).

Learned features with a dense descriptor map (XFeat, SuperPoint-like) implement
:class:`DenseDescriptor` by sampling their map bilinearly with :func:`sample_descriptor_map`.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class DenseDescriptor(Protocol):
    desc_kind: str  # "float" | "binary"

    def describe_at(self, image: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """Descriptors (N, D) for pixel positions ``xy`` (N, 2) in OpenCV pixels."""
        ...


def sample_descriptor_map(dmap: np.ndarray, xy: np.ndarray, stride: float = 1.0, normalize: bool = True) -> np.ndarray:
    """Bilinearly sample a (D, Hd, Wd) descriptor map at image pixels ``xy`` (N, 2).

    The map cell (i, j) is taken to describe the image pixel centre
    ``((j + 0.5) * stride - 0.5, (i + 0.5) * stride - 0.5)`` (pixel-centre convention of
    :mod:`plvo_bench.conventions`); positions outside are clamped to the border.
    """
    d, h, w = dmap.shape
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    gx = np.clip((xy[:, 0] + 0.5) / stride - 0.5, 0, w - 1)
    gy = np.clip((xy[:, 1] + 0.5) / stride - 0.5, 0, h - 1)
    x0 = np.minimum(np.floor(gx).astype(int), w - 2 if w > 1 else 0)
    y0 = np.minimum(np.floor(gy).astype(int), h - 2 if h > 1 else 0)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    ax, ay = (gx - x0)[None], (gy - y0)[None]
    out = (
        (1 - ax) * (1 - ay) * dmap[:, y0, x0]
        + ax * (1 - ay) * dmap[:, y0, x1]
        + (1 - ax) * ay * dmap[:, y1, x0]
        + ax * ay * dmap[:, y1, x1]
    ).T
    if normalize:
        out = out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)
    return out.astype(np.float32)
