"""The paper's Method 1 line matcher, written from SOLD2's published description
(PROTOCOLS.md): descriptors sampled along each line, a top-k prefilter on mean best
similarities, Needleman-Wunsch over the ordered samples of each candidate and of the
candidate reversed, and a mutual cross-check.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..registry import merge_config
from .dense import DenseFeatures


def needleman_wunsch(scores: np.ndarray, gap: float = 0.0) -> np.ndarray:
    """Best global alignment score of (..., n, m) pairwise scores (batched over ...)."""
    s = np.asarray(scores, dtype=np.float64)
    n, m = s.shape[-2:]
    G = np.zeros(s.shape[:-2] + (n + 1, m + 1))
    G[..., :, 0] = -gap * np.arange(n + 1)
    G[..., 0, :] = -gap * np.arange(m + 1)
    for i in range(n):
        for j in range(m):
            G[..., i + 1, j + 1] = np.maximum(
                np.maximum(G[..., i + 1, j] - gap, G[..., i, j + 1] - gap), G[..., i, j] + s[..., i, j]
            )
    return G[..., n, m]


def sample_line_points(lines: np.ndarray, num_samples: int, min_dist: float) -> tuple[np.ndarray, np.ndarray]:
    """(L, 4) -> points (L, num_samples, 2) evenly spaced with endpoints, valid mask (L, ns)."""
    lines = np.asarray(lines, dtype=np.float64).reshape(-1, 4)
    length = np.hypot(lines[:, 2] - lines[:, 0], lines[:, 3] - lines[:, 1])
    n = np.clip(np.floor(length / min_dist), 2, num_samples).astype(int)
    k = np.arange(num_samples)[None]
    t = k / np.maximum(n[:, None] - 1, 1)
    valid = k < n[:, None]
    t = np.where(valid, t, 0.0)
    p = lines[:, None, :2] + t[..., None] * (lines[:, None, 2:] - lines[:, None, :2])
    return p, valid


class Sold2LineMatcher:
    default_conf: dict[str, Any] = {
        "num_samples": 5,
        "min_dist_pts": 8.0,  # px between samples; short lines get fewer (at least 2)
        "top_k_candidates": 10,
        "cross_check": True,
        "gap": 0.0,  # Needleman-Wunsch gap cost
        "score_offset": 0.1,  # NW runs on S - offset: only pairs above it add to the score
        "sample_mode": None,  # descriptor sampling mode; None = the features' own
    }
    conf_ranges: dict[str, tuple[float, float]] = {
        "num_samples": (2, 256),
        "min_dist_pts": (0.0, 1000.0),
        "top_k_candidates": (1, 1000),
        "gap": (-10.0, 10.0),
        "score_offset": (0.0, 1.0),
    }

    def __init__(self, **config: Any):
        self.conf = merge_config(type(self).__name__, self.default_conf, config, ranges=self.conf_ranges)

    def _describe(self, lines: np.ndarray, feats: DenseFeatures) -> tuple[np.ndarray, np.ndarray]:
        c = self.conf
        p, valid = sample_line_points(lines, c["num_samples"], c["min_dist_pts"])
        d = feats.sample_descriptors(p.reshape(-1, 2), mode=c["sample_mode"]).numpy()
        return d.reshape(len(lines), c["num_samples"], -1), valid

    def _one_way(self, S: np.ndarray, v0: np.ndarray, v1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """S (L0, L1, n, m) point similarities -> best line j per line i and its NW score."""
        L0, L1 = S.shape[:2]
        best01 = S.max(3)  # (L0, L1, n): best match of each of i's points on j
        best10 = S.max(2)  # (L0, L1, m)
        s01 = (best01 * v0[:, None]).sum(2) / v0.sum(1)[:, None]
        s10 = (best10 * v1[None]).sum(2) / v1.sum(1)[None]
        pre = 0.5 * (s01 + s10)
        k = min(self.conf["top_k_candidates"], L1)
        cand = np.argsort(-pre, axis=1, kind="stable")[:, :k]  # (L0, k)
        Sc = np.take_along_axis(S, cand[:, :, None, None], axis=1)  # (L0, k, n, m)
        # The reversed candidate: the same samples in the opposite order (padding moves to
        # the front, where its -1 scores are never taken by NW anyway).
        Sc = np.concatenate([Sc, Sc[..., ::-1]], axis=1)
        nw = needleman_wunsch(Sc - self.conf["score_offset"], self.conf["gap"])  # (L0, 2k)
        b = nw.argmax(1)
        return cand[np.arange(L0), b % k], nw[np.arange(L0), b]

    def match(
        self, lines0: np.ndarray, feats0: DenseFeatures, lines1: np.ndarray, feats1: DenseFeatures
    ) -> tuple[np.ndarray, np.ndarray]:
        """-> (matches (K, 2) int64, NW scores (K,) float32)."""
        lines0 = np.asarray(lines0, dtype=np.float64).reshape(-1, 4)
        lines1 = np.asarray(lines1, dtype=np.float64).reshape(-1, 4)
        if len(lines0) == 0 or len(lines1) == 0:
            return np.zeros((0, 2), np.int64), np.zeros(0, np.float32)
        d0, v0 = self._describe(lines0, feats0)
        d1, v1 = self._describe(lines1, feats1)
        return self.match_descriptors(d0, v0, d1, v1)

    def match_descriptors(
        self, d0: np.ndarray, v0: np.ndarray, d1: np.ndarray, v1: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Sampled descriptors (L, ns, D) + valid masks (L, ns) -> matches, scores."""
        S = np.einsum("ind,jmd->ijnm", d0, d1)
        S = np.where(v0[:, None, :, None] & v1[None, :, None, :], S, -1.0)
        m01, sc01 = self._one_way(S, v0, v1)
        i = np.arange(len(d0))
        if self.conf["cross_check"]:
            m10, _ = self._one_way(S.transpose(1, 0, 3, 2), v1, v0)
            i = i[m10[m01] == i]
        return np.stack([i, m01[i]], 1).astype(np.int64), sc01[i].astype(np.float32)


def sold2_matcher(**config: Any) -> Sold2LineMatcher:
    """SOLD2-style line matcher (NW over sampled dense descriptors) -- the paper's Method 1."""
    return Sold2LineMatcher(**config)
