"""Training images and labels of the learned line detector, from rendered sequences.

Items are every ``stride``-th frame of each sequence, once per camera in ``cameras``.
Labels come from the frame's exact 2D GT (:mod:`plvo_bench.gt.lines2d`), restricted to
the segments a detector could see: at least ``min_length_px`` long and, where the
sequence stores per-condition line contrast, visible in that condition (contrast >=
``min_contrast``; a crease between two equally lit faces, or a far edge in fog, has no
gradient to learn from). In the (cropped) training frame:

- **junction map** (h/8, w/8) int64: per 8x8 cell the position ``row * 8 + col`` of a
  junction in it, 64 (the dustbin) where there is none. Junctions are the endpoints of
  the label segments after clipping them to the frame (a line leaving the crop ends at
  its border, as a line leaving the image does at inference). Several in one cell: one
  at random (SOLD2's rule).
- **heatmap** (h, w) float32: 1 on the pixels the label segments cross (a 1-px line
  drawn from the sub-pixel endpoints), 0 elsewhere.

Augmentation (training only, every draw from the caller's seeded generator): a random
crop, a horizontal flip, then gamma, gain and offset, a Gaussian blur (some images)
and Gaussian noise, on intensities in [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..dataset.layout import CAMERAS
from ..dataset.reader import Sequence
from ..dataset.sold2_labels import clip_segments
from ..errors import ConfigError
from ..registry import merge_config

CELL = 8
DUSTBIN = CELL * CELL
LABELS_DEFAULT: dict[str, Any] = {"min_length_px": 8.0, "min_contrast": 0.1}
LABELS_RANGES: dict[str, tuple[float, float]] = {"min_length_px": (0.0, 1000.0), "min_contrast": (0.0, 1.0)}
# [low, high] intervals drawn uniformly per image (gamma: log-uniformly)
AUGMENT_DEFAULT: dict[str, Any] = {
    "flip": True,
    "gamma": [0.7, 1.5],
    "gain": [0.6, 1.4],
    "offset": [-0.1, 0.1],
    "blur_prob": 0.2,
    "blur_sigma": [0.3, 1.2],
    "noise_std": [0.0, 0.03],
}
AUGMENT_RANGES: dict[str, tuple[float, float]] = {
    "gamma": (0.1, 10.0),
    "gain": (0.0, 10.0),
    "offset": (-1.0, 1.0),
    "blur_prob": (0.0, 1.0),
    "blur_sigma": (0.1, 10.0),
    "noise_std": (0.0, 1.0),
}
INTERVALS = ("gamma", "gain", "offset", "blur_sigma", "noise_std")


def augment_config(conf: dict[str, Any] | None, where: str = "augment") -> dict[str, Any]:
    c = merge_config(where, AUGMENT_DEFAULT, conf, ranges=AUGMENT_RANGES)
    for k in INTERVALS:
        v = c[k]
        if len(v) != 2 or v[0] > v[1]:
            raise ConfigError(f"{where}: config key '{k}': expected [low, high] with low <= high, got {v!r}")
    return c


@dataclass(frozen=True)
class Item:
    seq: int
    frame: int
    camera: str


@dataclass
class Sample:
    """One training frame: image in [0, 1] and its labels."""

    image: np.ndarray  # (h, w) float32
    junctions: np.ndarray  # (h/8, w/8) int64 cell classes, DUSTBIN = none
    heatmap: np.ndarray  # (h, w) float32 0/1
    segments: np.ndarray  # (S, 4) float64 label segments in this frame


def junction_labels(points: np.ndarray, size: tuple[int, int], rng: np.random.Generator | None) -> np.ndarray:
    """(ceil(h/8), ceil(w/8)) cell classes from (P, 2) x, y junctions in the (h, w) frame."""
    h, w = size
    lab = np.full((-(-h // CELL), -(-w // CELL)), DUSTBIN, np.int64)  # partial cells count
    if len(points) == 0:
        return lab
    xy = np.rint(points).astype(np.int64)
    x, y = np.clip(xy[:, 0], 0, w - 1), np.clip(xy[:, 1], 0, h - 1)
    order = rng.permutation(len(xy)) if rng is not None else np.arange(len(xy))
    # fancy assignment keeps the last write per cell: a random one under the permutation
    lab[y[order] // CELL, x[order] // CELL] = (y[order] % CELL) * CELL + x[order] % CELL
    return lab


def heatmap_labels(segments: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(h, w) float32: 1 on the pixels the segments cross (4 fractional bits of position)."""
    canvas = np.zeros(size, np.uint8)
    for x1, y1, x2, y2 in np.rint(np.asarray(segments, np.float64) * 16).astype(np.int64):
        cv2.line(canvas, (int(x1), int(y1)), (int(x2), int(y2)), 1, 1, cv2.LINE_8, 4)
    return canvas.astype(np.float32)


def frame_labels(
    segments: np.ndarray, size: tuple[int, int], min_length: float, rng: np.random.Generator | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Label segments (clipped to the frame, long enough), junction map, heatmap."""
    seg, inside = clip_segments(np.asarray(segments, np.float64).reshape(-1, 2, 2), size)
    seg = seg[inside]
    seg = seg[np.linalg.norm(seg[:, 0] - seg[:, 1], axis=1) >= max(min_length, 1e-6)].reshape(-1, 4)
    return seg, junction_labels(seg.reshape(-1, 2), size, rng), heatmap_labels(seg, size)


def photometric(img: np.ndarray, aug: dict[str, Any], rng: np.random.Generator) -> np.ndarray:
    """Seeded gamma, gain / offset, blur and noise of an image in [0, 1]."""
    lo, hi = np.log(aug["gamma"])
    f = np.power(img, np.exp(rng.uniform(lo, hi)))
    f = f * rng.uniform(*aug["gain"]) + rng.uniform(*aug["offset"])
    blur = rng.random() < aug["blur_prob"]
    sigma = rng.uniform(*aug["blur_sigma"])
    if blur:
        f = cv2.GaussianBlur(f.astype(np.float32), (0, 0), sigma)
    f = f + rng.normal(0.0, rng.uniform(*aug["noise_std"]), f.shape)
    return np.clip(f, 0.0, 1.0).astype(np.float32)


class DetectorData:
    """Images and GT of rendered sequences for the line detector (read on demand)."""

    def __init__(
        self,
        paths: list[Path],
        stride: int = 1,
        cameras: tuple[str, ...] | list[str] = ("left",),
        labels: dict[str, Any] | None = None,
    ):
        self.labels = merge_config("labels", LABELS_DEFAULT, labels, ranges=LABELS_RANGES)
        bad = [c for c in cameras if c not in CAMERAS]
        if bad or not cameras:
            raise ConfigError(f"data: key 'cameras': expected some of {list(CAMERAS)}, got {list(cameras)}")
        if stride < 1:
            raise ConfigError(f"data: stride: expected an integer >= 1, got {stride}")
        self.paths = [Path(p) for p in paths]
        self.sequences = [Sequence.open(p) for p in self.paths]
        self.items = [
            Item(s, i, cam)
            for s, seq in enumerate(self.sequences)
            for i in range(0, len(seq), stride)
            for cam in cameras
        ]

    def __len__(self) -> int:
        return len(self.items)

    def image(self, k: int) -> np.ndarray:
        it = self.items[k]
        return self.sequences[it.seq].image(it.camera, it.frame)

    def gt(self, k: int) -> tuple[np.ndarray, np.ndarray | None]:
        """All GT segments (S, 4) of the item and their visibility (None: no contrast)."""
        it = self.items[k]
        seq = self.sequences[it.seq]
        lines = seq.lines(it.frame)
        cam = CAMERAS.index(it.camera)
        contrast = seq.line_contrast(it.frame, lines)
        vis = None if contrast is None else np.nan_to_num(contrast[cam], nan=-1.0) >= self.labels["min_contrast"]
        return lines[cam].segments.astype(np.float64), vis

    def label_segments(self, k: int) -> np.ndarray:
        """The GT segments the labels are drawn from (visible where known)."""
        segs, vis = self.gt(k)
        return segs if vis is None else segs[vis]

    def full(self, k: int) -> Sample:
        """The whole image (padded at the bottom / right to the cell grid, edge values) and
        its labels, junctions chosen deterministically: validation."""
        img = self.image(k)
        h, w = img.shape
        ph, pw = -h % CELL, -w % CELL
        f = np.pad(img.astype(np.float32) / 255.0, ((0, ph), (0, pw)), mode="edge")
        seg, _, heat = frame_labels(self.label_segments(k), (h, w), self.labels["min_length_px"])
        junc_full = junction_labels(seg.reshape(-1, 2), (f.shape[0], f.shape[1]), None)
        heat_full = np.zeros(f.shape, np.float32)
        heat_full[:h, :w] = heat
        return Sample(f, junc_full, heat_full, seg)

    def sample(self, k: int, crop: tuple[int, int], aug: dict[str, Any], rng: np.random.Generator) -> Sample:
        """A random ``crop`` (h, w; multiples of 8, at most the image) of item ``k``,
        flipped and jittered as ``aug`` says, with its labels."""
        img = self.image(k)
        h, w = img.shape
        ch, cw = crop
        if ch > h or cw > w:
            raise ConfigError(f"train: key 'crop': {list(crop)} is larger than the {h}x{w} images of {self.paths[0]}")
        y0, x0 = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
        patch = img[y0 : y0 + ch, x0 : x0 + cw].astype(np.float32) / 255.0
        seg = self.label_segments(k) - np.array([x0, y0, x0, y0], np.float64)
        if aug["flip"] and rng.random() < 0.5:
            patch = patch[:, ::-1]
            seg = np.stack([cw - 1 - seg[:, 0], seg[:, 1], cw - 1 - seg[:, 2], seg[:, 3]], 1)
        seg, junc, heat = frame_labels(seg, (ch, cw), self.labels["min_length_px"], rng)
        return Sample(photometric(np.ascontiguousarray(patch), aug, rng), junc, heat, seg)

    def describe(self) -> list[dict[str, Any]]:
        return [{"path": str(p), "frames": len(s)} for p, s in zip(self.paths, self.sequences)]
