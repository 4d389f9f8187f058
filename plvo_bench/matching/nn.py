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


def nn_match(
    d0: np.ndarray,
    d1: np.ndarray,
    kind: str,
    ratio: float = 0.8,
    mutual: bool = True,
    max_distance: float | None = None,
    allowed: np.ndarray | None = None,
) -> Matches:
    if len(d0) == 0 or len(d1) == 0:
        return Matches.empty()
    norm = cv2.NORM_HAMMING if kind == "binary" else cv2.NORM_L2
    if kind != "binary":
        d0, d1 = np.ascontiguousarray(d0, np.float32), np.ascontiguousarray(d1, np.float32)
    bf = cv2.BFMatcher(norm)
    mask = None if allowed is None else allowed.astype(np.uint8)
    # one k=2 search gives the forward best match and the ratio test (was two searches)
    j, dist, ok = _best2(bf, d0, d1, mask, ratio) if ratio < 1.0 else _best(bf, d0, d1, mask)
    if mutual:
        jb, _, okb = _best(bf, d1, d0, None if allowed is None else allowed.T.astype(np.uint8).copy())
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


def _best2(bf, q, t, mask, ratio):
    """Best match per query and whether it passes the ratio test against the second best."""
    res = bf.knnMatch(q, t, k=2, mask=mask) if mask is not None else bf.knnMatch(q, t, k=2)
    j = np.full(len(q), -1, np.int64)
    dist = np.full(len(q), np.inf)
    ok = np.zeros(len(q), bool)
    for r in res:
        if r:
            i = r[0].queryIdx
            j[i], dist[i] = r[0].trainIdx, r[0].distance
            # a single admissible candidate is unambiguous
            ok[i] = len(r) == 1 or r[0].distance < ratio * r[1].distance
    return j, dist, ok


_POPCOUNT = np.array([bin(i).count("1") for i in range(256)], np.uint8)


def pair_distances(d0: np.ndarray, d1: np.ndarray, i: np.ndarray, j: np.ndarray, kind: str) -> np.ndarray:
    """Descriptor distances of the listed pairs only (Hamming for binary, L2 for float)."""
    if kind == "binary":
        return _POPCOUNT[np.bitwise_xor(d0[i], d1[j])].sum(axis=1, dtype=np.int64).astype(np.float64)
    diff = np.asarray(d0, np.float32)[i] - np.asarray(d1, np.float32)[j]
    return np.sqrt((diff * diff).sum(axis=1)).astype(np.float64)


def sparse_nn_match(
    d0: np.ndarray,
    d1: np.ndarray,
    i: np.ndarray,
    j: np.ndarray,
    kind: str,
    ratio: float = 0.8,
    mutual: bool = True,
    max_distance: float | None = None,
) -> Matches:
    """:func:`nn_match` restricted to candidate pairs (i[k], j[k]): same rules (ratio test
    among a query's candidates, a lone candidate is unambiguous, mutual check), but only the
    listed distances are computed. For sparse gates (stereo rows) this is far cheaper than
    a masked brute-force search over all pairs."""
    n0, n1 = len(d0), len(d1)
    if len(i) == 0 or n0 == 0 or n1 == 0:
        return Matches.empty()
    dist = pair_distances(d0, d1, i, j, kind)
    best0, second0, arg0 = _group_best(i, dist, j, n0)
    ok = np.isfinite(best0)
    if ratio < 1.0:
        ok &= ~np.isfinite(second0) | (best0 < ratio * second0)
    if mutual:
        best1, _, arg1 = _group_best(j, dist, i, n1)
        jj = np.clip(arg0, 0, n1 - 1)
        ok &= (arg0 >= 0) & (arg1[jj] == np.arange(n0))
    if max_distance is not None:
        ok &= best0 <= max_distance
    q = np.where(ok)[0]
    idx = np.stack([q, arg0[q]], axis=1).astype(np.int64)
    scores = np.clip(1.0 - best0[q] / _MAX_DIST[kind], 0, 1)
    return Matches(idx, scores.astype(np.float32))


def _group_best(g: np.ndarray, dist: np.ndarray, other: np.ndarray, n: int):
    """Per group id in [0, n): best distance, second-best distance, partner of the best
    (ties: lowest partner index, as the brute-force matcher's first hit)."""
    order = np.lexsort((other, dist, g))
    gs, ds, os_ = g[order], dist[order], other[order]
    first = np.ones(len(gs), bool)
    first[1:] = gs[1:] != gs[:-1]
    best = np.full(n, np.inf)
    arg = np.full(n, -1, np.int64)
    best[gs[first]], arg[gs[first]] = ds[first], os_[first]
    second = np.full(n, np.inf)
    sec = np.zeros(len(gs), bool)
    sec[1:] = (~first[1:]) & first[:-1]
    second[gs[sec]] = ds[sec]
    return best, second, arg
