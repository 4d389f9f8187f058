"""Plain data produced by feature components (points, line segments)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class Keypoints:
    """Point features in OpenCV pixels. ``desc`` is (N, D): uint8 bytes for binary
    descriptors (Hamming), float32 for float descriptors (L2)."""

    xy: np.ndarray  # (N, 2) float32
    scores: np.ndarray  # (N,) float32
    desc: np.ndarray  # (N, D)
    desc_kind: str  # "binary" | "float"
    cv: list[Any] | None = field(default=None, repr=False)  # cv2.KeyPoint list, OpenCV-only

    def __len__(self) -> int:
        return int(len(self.xy))

    def subset(self, idx: np.ndarray) -> "Keypoints":
        idx = np.asarray(idx, dtype=np.int64)
        cv = [self.cv[i] for i in idx] if self.cv is not None else None
        return Keypoints(self.xy[idx], self.scores[idx], self.desc[idx], self.desc_kind, cv)

    @classmethod
    def empty(cls, dim: int = 32, kind: str = "binary") -> "Keypoints":
        dt = np.uint8 if kind == "binary" else np.float32
        return cls(np.zeros((0, 2), np.float32), np.zeros(0, np.float32), np.zeros((0, dim), dt), kind, [])


@dataclass
class Lines:
    """Line segments (x1, y1, x2, y2) in OpenCV pixels; ``desc`` (L, D) once described."""

    segments: np.ndarray  # (L, 4) float32
    desc: np.ndarray | None = None
    desc_kind: str | None = None  # "binary" | "float" once described

    def __len__(self) -> int:
        return int(len(self.segments))

    @property
    def lengths(self) -> np.ndarray:
        s = self.segments
        return np.hypot(s[:, 2] - s[:, 0], s[:, 3] - s[:, 1])

    @property
    def angles(self) -> np.ndarray:
        """Undirected direction in [0, pi)."""
        s = self.segments
        return np.mod(np.arctan2(s[:, 3] - s[:, 1], s[:, 2] - s[:, 0]), np.pi)

    def subset(self, idx: np.ndarray) -> "Lines":
        idx = np.asarray(idx, dtype=np.int64)
        return Lines(self.segments[idx], None if self.desc is None else self.desc[idx], self.desc_kind)

    @classmethod
    def empty(cls) -> "Lines":
        return cls(np.zeros((0, 4), np.float32))


def sample_segments(segments: np.ndarray, n: int) -> np.ndarray:
    """(L, 4) segments -> (L, n, 2) evenly spaced points, endpoints included."""
    t = np.linspace(0.0, 1.0, n)[None, :, None]
    p0, p1 = segments[:, None, :2], segments[:, None, 2:]
    return (p0 + t * (p1 - p0)).astype(np.float64)


def filter_segments(
    segments: np.ndarray | None, min_length: float, mask: np.ndarray | None, max_masked_fraction: float = 0.2
) -> np.ndarray:
    """Drop short segments and those lying mostly outside ``mask`` (True = usable pixel)."""
    if segments is None or len(segments) == 0:
        return np.zeros((0, 4), np.float32)
    s = np.asarray(segments, dtype=np.float32).reshape(-1, 4)
    s = s[np.hypot(s[:, 2] - s[:, 0], s[:, 3] - s[:, 1]) >= min_length]
    if mask is not None and len(s):
        h, w = mask.shape
        pts = sample_segments(s, 9)
        u = np.clip(np.rint(pts[..., 0]).astype(int), 0, w - 1)
        v = np.clip(np.rint(pts[..., 1]).astype(int), 0, h - 1)
        bad = (~mask[v, u]).mean(axis=1)
        s = s[bad <= max_masked_fraction]
    return s
