"""L-points (paper Sec. III-A): pixels sampled along each detected line where the point
detector is confident, described by sampling the dense descriptor map, each carrying
the index of its line.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..registry import merge_config
from .dense import DenseFeatures, FeatureError

DEFAULT_CONF: dict[str, Any] = {
    "spacing_px": 4.0,  # distance between consecutive samples along a line
    # XFeat score map: keypoints score ~0.06-0.17, the 90th percentile of all pixels is
    # ~0.004 (synthetic 640x480); edges score lower than corners, hence a low default.
    "conf_threshold": 0.004,
    "min_per_line": 4,  # keep the most confident samples when fewer pass the threshold
    "max_per_line": 32,  # most confident first
    "border_px": 2.0,  # samples closer than this to the image border are dropped
}
CONF_RANGES: dict[str, tuple[float, float]] = {
    "spacing_px": (0.1, 1000.0),
    "conf_threshold": (0.0, 1.0),
    "min_per_line": (1, 1024),
    "max_per_line": (1, 1024),
    "border_px": (0.0, 1000.0),
}


@dataclass
class LPoints:
    keypoints: np.ndarray  # (Q, 2) float32 pixels
    scores: np.ndarray  # (Q,) detector confidence
    descriptors: np.ndarray  # (Q, D) L2-normalised
    line_index: np.ndarray  # (Q,) int64 index into the line array
    t: np.ndarray  # (Q,) position along the line in [0, 1] (0 = first endpoint)

    def __len__(self) -> int:
        return len(self.keypoints)


def _check_lines(lines: np.ndarray) -> np.ndarray:
    lines = np.asarray(lines, dtype=np.float64)
    if lines.size == 0:
        return lines.reshape(0, 4)
    if lines.ndim != 2 or lines.shape[1] != 4:
        raise FeatureError(f"lines: expected an (L, 4) array of (x1, y1, x2, y2), got shape {lines.shape}")
    return lines


def sample_lpoints(lines: np.ndarray, feats: DenseFeatures, **config: Any) -> LPoints:
    c = merge_config("lpoints config", DEFAULT_CONF, config, ranges=CONF_RANGES)
    lines = _check_lines(lines)
    W, H = feats.image_size
    b = c["border_px"]
    pts, idx, ts = [], [], []
    for li, (x1, y1, x2, y2) in enumerate(lines):
        length = float(np.hypot(x2 - x1, y2 - y1))
        n = max(2, int(np.floor(length / c["spacing_px"])) + 1)
        t = np.linspace(0.0, 1.0, n)
        p = np.stack([x1 + t * (x2 - x1), y1 + t * (y2 - y1)], 1)
        inside = (p[:, 0] >= b - 0.5) & (p[:, 0] <= W - 0.5 - b) & (p[:, 1] >= b - 0.5) & (p[:, 1] <= H - 0.5 - b)
        pts.append(p[inside])
        ts.append(t[inside])
        idx.append(np.full(int(inside.sum()), li))
    if not pts or sum(len(p) for p in pts) == 0:
        D = feats.dim
        return LPoints(
            np.zeros((0, 2), np.float32),
            np.zeros(0, np.float32),
            np.zeros((0, D), np.float32),
            np.zeros(0, np.int64),
            np.zeros(0),
        )
    allp, allt, alli = np.concatenate(pts), np.concatenate(ts), np.concatenate(idx)
    conf = feats.sample_scores(allp).numpy()
    keep = np.zeros(len(allp), bool)
    start = 0
    for p in pts:
        sl = slice(start, start + len(p))
        start += len(p)
        cf = conf[sl]
        order = np.argsort(-cf, kind="stable")
        n_ok = int((cf >= c["conf_threshold"]).sum())
        n_keep = min(len(cf), max(n_ok, c["min_per_line"]), c["max_per_line"])
        k = np.zeros(len(cf), bool)
        k[order[:n_keep]] = True
        keep[sl] = k
    kp = allp[keep]
    desc = feats.sample_descriptors(kp).numpy()
    return LPoints(
        kp.astype(np.float32),
        conf[keep].astype(np.float32),
        desc.astype(np.float32),
        alli[keep].astype(np.int64),
        allt[keep],
    )
