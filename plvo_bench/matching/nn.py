"""Descriptor nearest-neighbour matching: mutual check + Lowe ratio test.

Shared by the point and line matchers. OpenCV's brute-force matcher does the distance
work (SIMD Hamming / L2); an optional boolean ``allowed`` (N0, N1) mask encodes geometric
gates (epipolar rows, angle consistency) so gated pairs never compete in the ratio test.
"""
from __future__ import annotations

import cv2
import numpy as np

from .types import Matches

_MAX_DIST = {"binary": 256.0, "float": 2.0}


def nn_match(d0: np.ndarray, d1: np.ndarray, kind: str, ratio: float = 0.8, mutual: bool = True,
             max_distance: float | None = None, allowed: np.ndarray | None = None) -> Matches:
    if len(d0) == 0 or len(d1) == 0:
        return Matches.empty()
    norm = cv2.NORM_HAMMING if kind == "binary" else cv2.NORM_L2
    if kind != "binary":
        d0, d1 = np.ascontiguousarray(d0, np.float32), np.ascontiguousarray(d1, np.float32)
    bf = cv2.BFMatcher(norm)
    m01 = _best(bf, d0, d1, None if allowed is None else allowed.astype(np.uint8))
    j, dist, ok = m01
    if ratio < 1.0:
        ok &= _ratio_ok(bf, d0, d1, allowed, ratio)
    if mutual:
        jb, _, okb = _best(bf, d1, d0, None if allowed is None else allowed.T.astype(np.uint8).copy())
        back = np.full(len(d0), -1)
        valid = np.where(okb)[0]
        back_ok = np.zeros(len(d1), bool)
        back_ok[valid] = True
        ok &= back_ok[np.clip(j, 0, len(d1) - 1)] & (jb[np.clip(j, 0, len(d1) - 1)] == np.arange(len(d0)))
    if max_distance is not None:
        ok &= dist <= max_distance
    i = np.where(ok)[0]
    idx = np.stack([i, j[i]], axis=1).astype(np.int64)
    scores = np.clip(1.0 - dist[i] / (_MAX_DIST[kind] if kind == "binary" else _MAX_DIST[kind]), 0, 1)
    return Matches(idx, scores.astype(np.float32))


def _best(bf, q, t, mask):
    res = bf.knnMatch(q, t, k=1, mask=mask) if mask is not None else bf.knnMatch(q, t, k=1)
    j = np.full(len(q), -1, np.int64)
    dist = np.full(len(q), np.inf)
    for r in res:
        if r:
            j[r[0].queryIdx], dist[r[0].queryIdx] = r[0].trainIdx, r[0].distance
    return j, dist, j >= 0


def _ratio_ok(bf, q, t, allowed, ratio):
    mask = None if allowed is None else allowed.astype(np.uint8)
    res = bf.knnMatch(q, t, k=2, mask=mask) if mask is not None else bf.knnMatch(q, t, k=2)
    ok = np.zeros(len(q), bool)
    for r in res:
        if len(r) == 1:
            ok[r[0].queryIdx] = True  # a single admissible candidate is unambiguous
        elif len(r) >= 2:
            ok[r[0].queryIdx] = r[0].distance < ratio * r[1].distance
    return ok
