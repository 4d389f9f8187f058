"""L-points (paper Sec. III-A): pixels sampled along each detected line where the point
detector is confident, described by sampling the dense descriptor map, each carrying
the index of its line.

Line-aware descriptors (issue 13, item 3): XFeat's descriptor map has 8-px cells, so two
parallel lines 2-5 px apart get nearly the same centre descriptor, and position encoding
alone cannot tell them apart. Two optional additions say what distinguishes an L-point's
line: ``side_offset_px`` > 0 also samples the map at that distance on both sides of the
line (along its normal), and ``line_geometry`` appends the line's orientation (as
cos 2a, sin 2a, which does not change when the endpoints swap) and its length over the
image's longer side. The descriptor then is ``[centre (D), side + (D), side - (D),
geometry (3)]`` (:func:`descriptor_dim`); a matcher maps it back to D with a learned
projection that starts as "centre only" (``GlueMatcher`` ``input_dim``).

Which side is "+" must be the same in both images although line detectors do not keep
endpoint order: the direction is made canonical (``dx + dy >= 0``), so only lines close
to the (1, -1) diagonal can flip between views, a direction rarer in street scenes than
the horizontal and vertical edges a "dx >= 0" or "dy >= 0" rule would put on the seam.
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
    # 0 = off; else also describe each L-point by the map this far on both sides of its line
    "side_offset_px": 0.0,
    "line_geometry": False,  # append (cos 2a, sin 2a, length / max(W, H)) of the line
}
CONF_RANGES: dict[str, tuple[float, float]] = {
    "spacing_px": (0.1, 1000.0),
    "conf_threshold": (0.0, 1.0),
    "min_per_line": (1, 1024),
    "max_per_line": (1, 1024),
    "border_px": (0.0, 1000.0),
    "side_offset_px": (0.0, 64.0),
}
N_GEOMETRY = 3  # cos 2a, sin 2a, relative length


def descriptor_dim(dense_dim: int, config: dict[str, Any] | None = None) -> int:
    """Length of an L-point descriptor sampled with ``config`` from a D-dim dense map."""
    c = merge_config("lpoints config", DEFAULT_CONF, config, ranges=CONF_RANGES)
    return dense_dim * (3 if c["side_offset_px"] > 0 else 1) + (N_GEOMETRY if c["line_geometry"] else 0)


@dataclass
class LPoints:
    keypoints: np.ndarray  # (Q, 2) float32 pixels
    scores: np.ndarray  # (Q,) detector confidence
    descriptors: np.ndarray  # (Q, descriptor_dim(D, config)): L2-normalised centre first, then sides, geometry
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
    """L-points of every line at once (the VO samples ~170 lines per image three times a
    frame; a loop over lines cost ~10 ms per call). Per line: ``n = max(2, floor(length /
    spacing_px) + 1)`` evenly spaced samples, ``t`` as ``np.linspace(0, 1, n)`` to the
    bit, those inside the border kept, then its ``max(n_ok, min_per_line)`` most confident
    (at most ``max_per_line``; ties keep the earlier sample), in line order."""
    c = merge_config("lpoints config", DEFAULT_CONF, config, ranges=CONF_RANGES)
    lines = _check_lines(lines)
    W, H = feats.image_size
    b = c["border_px"]
    x1, y1, x2, y2 = lines.T
    length = np.hypot(x2 - x1, y2 - y1)
    n = np.maximum(2, np.floor(length / c["spacing_px"]).astype(np.int64) + 1) if len(lines) else np.zeros(0, int)
    li = np.repeat(np.arange(len(lines)), n)
    k = np.arange(len(li)) - np.repeat(np.cumsum(n) - n, n)  # sample index within its line
    # np.linspace(0, 1, n) computes arange(n) * (1 / (n - 1)) and sets the last to 1 exactly
    t = k * (1.0 / (n - 1))[li]
    t[k == n[li] - 1] = 1.0
    px = x1[li] + t * (x2 - x1)[li]
    py = y1[li] + t * (y2 - y1)[li]
    inside = (px >= b - 0.5) & (px <= W - 0.5 - b) & (py >= b - 0.5) & (py <= H - 0.5 - b)
    if not inside.any():
        D = descriptor_dim(feats.dim, c)
        return LPoints(
            np.zeros((0, 2), np.float32),
            np.zeros(0, np.float32),
            np.zeros((0, D), np.float32),
            np.zeros(0, np.int64),
            np.zeros(0),
        )
    allp, allt, alli = np.stack([px, py], 1)[inside], t[inside], li[inside]
    conf = feats.sample_scores(allp).numpy()
    # per line: most confident first, ties in sample order (a stable sort within the line)
    order = np.lexsort((np.arange(len(allp)), -conf, alli))
    cnt = np.bincount(alli, minlength=len(lines))
    rank = np.empty(len(allp), np.int64)
    rank[order] = np.arange(len(allp)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    n_ok = np.bincount(alli, weights=conf >= c["conf_threshold"], minlength=len(lines)).astype(np.int64)
    n_keep = np.minimum(np.minimum(cnt, np.maximum(n_ok, c["min_per_line"])), c["max_per_line"])
    keep = rank < n_keep[alli]
    kp = allp[keep]
    desc = _describe(feats, kp, lines, alli[keep], c)
    return LPoints(
        kp.astype(np.float32),
        conf[keep].astype(np.float32),
        desc.astype(np.float32),
        alli[keep].astype(np.int64),
        allt[keep],
    )


def canonical_directions(lines: np.ndarray) -> np.ndarray:
    """(L, 2) unit direction of each line with ``dx + dy >= 0`` (see the module docstring)."""
    d = lines[:, 2:4] - lines[:, 0:2]
    d = np.where((d[:, 0] + d[:, 1] < 0)[:, None], -d, d)
    n = np.linalg.norm(d, axis=1, keepdims=True)
    return d / np.where(n > 0, n, 1.0)


def _describe(feats: DenseFeatures, kp: np.ndarray, lines: np.ndarray, li: np.ndarray, c: dict) -> np.ndarray:
    """[centre, side +, side -, geometry] descriptors of L-points ``kp`` on lines ``li``."""
    parts = [feats.sample_descriptors(kp).numpy()]
    if c["side_offset_px"] > 0 or c["line_geometry"]:
        u = canonical_directions(lines)[li]
    if c["side_offset_px"] > 0:
        W, H = feats.image_size
        normal = np.stack([-u[:, 1], u[:, 0]], 1)
        # Clamped to the outermost pixel centres: the dense sampler maps those to the map's
        # edge, where half the bilinear weight still falls on the map; farther out it reads
        # only zero padding, whose normalised descriptor would be all zeros.
        lo, hi = np.array([0.0, 0.0]), np.array([W - 1.0, H - 1.0])
        for sign in (1.0, -1.0):
            side = np.clip(kp + sign * c["side_offset_px"] * normal, lo, hi)
            parts.append(feats.sample_descriptors(side).numpy())
    if c["line_geometry"]:
        W, H = feats.image_size
        seg = lines[li]
        length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]) / max(W, H)
        # angle doubling: a and a + pi (swapped endpoints) give the same values
        cos2, sin2 = u[:, 0] ** 2 - u[:, 1] ** 2, 2.0 * u[:, 0] * u[:, 1]
        parts.append(np.stack([cos2, sin2, length], 1))
    return np.concatenate(parts, axis=1) if len(parts) > 1 else parts[0]
