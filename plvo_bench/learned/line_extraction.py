"""SOLD2-style line extraction from a junction probability map and a line heatmap (numpy).

Given the two full-resolution maps a junction + heatmap network predicts
(:mod:`plvo_bench.learned.line_detector`), segments are found as in SOLD2 (Pautrat et
al. 2021, section 3.3), vectorised over all candidates at once:

1. **Junctions**: local maxima of the junction probability within a
   ``(2 nms_radius + 1)``-pixel square that reach ``junction_threshold``, the
   ``max_junctions`` strongest kept.
2. **Candidates**: every pair of junctions at least ``min_length`` apart.
3. **Heatmap test**: ``num_samples`` points spread along the candidate (centres of equal
   sub-intervals) read the heatmap after a ``(2 local_max_px + 1)`` max filter, so a
   junction one pixel off its line still reads the line (SOLD2's local-max sampling). A
   candidate is a segment when the mean reaches ``min_mean_heat`` and at least
   ``min_inlier_fraction`` of its samples reach ``inlier_threshold``; the
   ``max_candidates`` of the highest mean go on.
4. **Containment suppression**: a segment both of whose ends lie within ``suppress_px``
   of a longer accepted segment (of its line, inside its extent lengthened by
   ``suppress_px`` at both ends) is dropped (A-B and B-C go when A-C along the same
   edge passes; near-duplicates from neighbouring junctions go too), so an edge is
   reported once, end to end, like the merged collinear GT lines.
5. The ``max_lines`` longest segments are returned (the rule of the OpenCV detectors).
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from ..registry import merge_config

DEFAULT_CONF: dict[str, Any] = {
    "junction_threshold": 1 / 65,  # SOLD2's detection threshold: above a uniform cell softmax
    "nms_radius": 3,  # px
    "max_junctions": 300,
    "num_samples": 32,
    "local_max_px": 1,
    "inlier_threshold": 0.5,
    "min_mean_heat": 0.5,
    "min_inlier_fraction": 0.9,
    "suppress_px": 2.0,
    # accepted candidates that reach the suppression, best mean heat first: bounds its
    # quadratic cost where a poor heatmap passes thousands (an untrained net: ~20k)
    "max_candidates": 1000,
    "min_length": 20.0,
    "max_lines": 300,
}
CONF_RANGES: dict[str, tuple[float, float]] = {
    "junction_threshold": (0.0, 1.0),
    "nms_radius": (0, 32),
    "max_junctions": (2, 4000),
    "num_samples": (2, 1024),
    "local_max_px": (0, 8),
    "inlier_threshold": (0.0, 1.0),
    "min_mean_heat": (0.0, 1.0),
    "min_inlier_fraction": (0.0, 1.0),
    "suppress_px": (0.0, 50.0),
    "max_candidates": (1, 100_000),
    "min_length": (0.0, 10_000.0),
    "max_lines": (1, 100_000),
}
_PAIR_CHUNK = 1 << 16  # candidate pairs scored per block (bounds memory at 4000 junctions)


def extraction_config(conf: dict[str, Any] | None) -> dict[str, Any]:
    return merge_config("line extraction", DEFAULT_CONF, conf, ranges=CONF_RANGES)


def _dilate(a: np.ndarray, r: int) -> np.ndarray:
    if r <= 0:
        return a
    return cv2.dilate(a, np.ones((2 * r + 1, 2 * r + 1), np.uint8))


def find_junctions(prob: np.ndarray, conf: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """Step 1: (N, 2) float32 x, y of the junctions and their (N,) probabilities."""
    prob = np.ascontiguousarray(prob, np.float32)
    peak = (prob >= _dilate(prob, int(conf["nms_radius"]))) & (prob >= conf["junction_threshold"])
    ys, xs = np.nonzero(peak)
    s = prob[ys, xs]
    order = np.argsort(-s, kind="stable")[: int(conf["max_junctions"])]
    return np.stack([xs[order], ys[order]], 1).astype(np.float32), s[order]


def score_candidates(
    junctions: np.ndarray, heat: np.ndarray, conf: dict[str, Any]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steps 2-3: accepted (L, 4) segments, their mean heat and inlier fraction."""
    n = len(junctions)
    i, j = np.triu_indices(n, 1)
    a, b = junctions[i].astype(np.float32), junctions[j].astype(np.float32)
    keep = np.hypot(*(b - a).T) >= conf["min_length"]
    a, b = a[keep], b[keep]
    pooled = _dilate(np.ascontiguousarray(heat, np.float32), int(conf["local_max_px"]))
    h, w = pooled.shape
    flat = pooled.ravel()
    k = int(conf["num_samples"])
    t = ((np.arange(k) + 0.5) / k).astype(np.float32)
    segs, means, inliers = [], [], []
    for s in range(0, len(a), _PAIR_CHUNK):
        pa, pb = a[s : s + _PAIR_CHUNK], b[s : s + _PAIR_CHUNK]
        d = pb - pa
        u = np.clip(np.rint(pa[:, :1] + t[None] * d[:, :1]), 0, w - 1).astype(np.int32)  # (P, k)
        v = np.clip(np.rint(pa[:, 1:] + t[None] * d[:, 1:]), 0, h - 1).astype(np.int32)
        vals = flat.take(v * w + u)
        mean, inl = vals.mean(1), (vals >= conf["inlier_threshold"]).mean(1)
        ok = (mean >= conf["min_mean_heat"]) & (inl >= conf["min_inlier_fraction"])
        segs.append(np.concatenate([pa[ok], pb[ok]], 1))
        means.append(mean[ok])
        inliers.append(inl[ok])
    if not segs:
        return np.zeros((0, 4), np.float32), np.zeros(0, np.float32), np.zeros(0)
    return np.concatenate(segs), np.concatenate(means), np.concatenate(inliers)


def _contained(p: np.ndarray, s: np.ndarray, px: float) -> np.ndarray:
    """(P, S): point p lies within ``px`` of segment s's line and within its extent
    lengthened by ``px`` at both ends (a box around the segment, no (P, S, 2) temporaries)."""
    a = s[:, :2]
    d = s[:, 2:] - a
    length = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
    ux, uy = d[:, 0] / length, d[:, 1] / length
    qx, qy = p[:, :1] - a[None, :, 0], p[:, 1:] - a[None, :, 1]
    along = qx * ux[None] + qy * uy[None]
    return (np.abs(qx * uy[None] - qy * ux[None]) <= px) & (along >= -px) & (along <= length[None] + px)


def suppress_contained(segs: np.ndarray, px: float) -> np.ndarray:
    """Step 4: indices of the segments kept (longest first)."""
    if len(segs) == 0:
        return np.zeros(0, np.int64)
    lens = np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1])
    order = np.argsort(-lens, kind="stable")
    s = segs[order].astype(np.float32)
    contained = np.zeros(len(s), bool)
    rows = max(1, _PAIR_CHUNK * 4 // len(s))  # bounds the (rows, S) temporaries
    for r in range(0, len(s), rows):
        part = s[r : r + rows]
        inside = _contained(part[:, :2], s, px) & _contained(part[:, 2:], s, px)
        # only a segment earlier in the order (longer, or as long with a lower index) suppresses
        inside &= np.arange(len(s))[None] < np.arange(r, r + len(part))[:, None]
        contained[r : r + len(part)] = inside.any(1)
    return order[~contained]


def extract_lines(prob: np.ndarray, heat: np.ndarray, conf: dict[str, Any] | None = None) -> np.ndarray:
    """(L, 4) float32 x1 y1 x2 y2 segments from a junction probability map and a line
    heatmap, both (H, W) in [0, 1] at the image's resolution (OpenCV pixels)."""
    c = extraction_config(conf)
    if prob.shape != heat.shape or prob.ndim != 2:
        raise ValueError(f"junction map {prob.shape} and heatmap {heat.shape}: expected the same (H, W)")
    junctions, _ = find_junctions(prob, c)
    segs, mean, _ = score_candidates(junctions, heat, c)
    segs = segs[np.argsort(-mean, kind="stable")[: int(c["max_candidates"])]]
    segs = segs[suppress_contained(segs, c["suppress_px"])]
    return segs[: int(c["max_lines"])].astype(np.float32)  # longest first already
