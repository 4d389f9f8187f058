"""Tiny sequences of drawn rectangles with their exact edges as 2D line GT, written as real
sequence folders (no renderer): the line-detection metric and the learned detector's
tests read them through :class:`plvo_bench.dataset.reader.Sequence`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from plvo_bench.conventions import Intrinsics, StereoRig
from plvo_bench.dataset.writer import FrameData, SequenceWriter
from plvo_bench.gt.lines2d import Lines2D


def rect_edges(x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    """The 4 edges (4, 4) of the filled pixel block [x0, x1) x [y0, y1): pixel borders."""
    a, b, c, d = x0 - 0.5, y0 - 0.5, x1 - 0.5, y1 - 0.5
    return np.array([[a, b, c, b], [c, b, c, d], [c, d, a, d], [a, d, a, b]], np.float32)


def drawn_frame(rng: np.random.Generator, w: int, h: int, n_rects: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """A grey image with ``n_rects`` bright rectangles (>= 24 px sides) and their edges."""
    img = np.full((h, w), 50, np.uint8)
    segs = []
    for _ in range(n_rects):
        x0, y0 = int(rng.integers(2, w - 27)), int(rng.integers(2, h - 27))
        x1 = int(rng.integers(x0 + 24, min(w - 2, x0 + 48) + 1))
        y1 = int(rng.integers(y0 + 24, min(h - 2, y0 + 36) + 1))
        img[y0:y1, x0:x1] = int(rng.integers(150, 230))
        segs.append(rect_edges(x0, y0, x1, y1))
    return img, np.concatenate(segs)


def _lines(segs: np.ndarray) -> Lines2D:
    n = len(segs)
    return Lines2D(
        segs.astype(np.float32),
        np.arange(n, dtype=np.int64),
        np.zeros(n, np.int64),
        np.zeros((n, 2, 3)),
        np.tile([0.0, 1.0], (n, 1)),
    )


def write_drawn_sequence(
    root: Path, name: str, seed: int, frames: int = 3, w: int = 64, h: int = 48, condition: str = "clear"
) -> Path:
    """``root/name/condition``: ``frames`` stereo frames (right = left), world seed ``seed``
    in the manifest, GT = the drawn edges (later rectangles may cover earlier edges: the
    GT keeps them, as a detector-agnostic truth would not, so tests use one rectangle or
    read the numbers as bounds)."""
    rng = np.random.default_rng(seed)
    w_ = SequenceWriter(root, name, condition)
    rig = StereoRig(Intrinsics.from_fov(w, h, 70.0), 0.5)
    w_.write_static(rig, np.arange(frames) / 10.0, np.tile(np.eye(4), (frames, 1, 1)))
    for i in range(frames):
        img, segs = drawn_frame(rng, w, h, n_rects=1)
        zd, zi = np.zeros((h, w), np.float32), np.zeros((h, w), np.uint16)
        w_.write_frame(i, FrameData(img, img.copy(), zd, zd, zi, zi, _lines(segs), _lines(segs)))
    w_.finalize({"seeds": {"scenario": seed}})
    return root / name / condition
