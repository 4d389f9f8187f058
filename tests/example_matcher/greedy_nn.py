"""A new point matcher in one module (docs/plugins.md, "Adding a matcher"); ``methods.toml`` beside
it is the one data entry that makes it a VO method. Registered when the method's
``modules`` imports this file.

``greedy-nn``: every keypoint of image 0 takes its nearest descriptor in image 1 (Hamming
for binary descriptors, L2 for float), inside the caller's ``allowed`` gate and below
``max_distance``; a keypoint of image 1 claimed twice keeps the closer claim (one-to-one).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from plvo_bench.features.types import Keypoints
from plvo_bench.matching import POINT_MATCHERS
from plvo_bench.matching.types import Matches
from plvo_bench.registry import merge_config

_POPCOUNT = np.array([i.bit_count() for i in range(256)], np.uint16)


def distances(d0: np.ndarray, d1: np.ndarray, kind: str) -> np.ndarray:
    """(N0, N1) descriptor distances: Hamming bits for 'binary', L2 for 'float'."""
    if kind == "binary":
        return _POPCOUNT[np.bitwise_xor(d0[:, None, :], d1[None, :, :])].sum(-1).astype(np.float32)
    diff = d0[:, None, :].astype(np.float32) - d1[None, :, :].astype(np.float32)
    return np.sqrt((diff**2).sum(-1))


@POINT_MATCHERS.register("greedy-nn", "one-way nearest neighbour, one-to-one by distance (example)")
class GreedyNN:
    default_conf: ClassVar[dict[str, Any]] = {"max_distance": 64.0}  # bits for ORB's 256-bit descriptors
    # both ends of every number (a float descriptor's L2 distance may exceed 256)
    conf_ranges: ClassVar[dict[str, tuple[float, float]]] = {"max_distance": (0.0, 100_000.0)}

    def __init__(self, **conf: Any):
        self.conf = merge_config("greedy-nn", self.default_conf, conf, ranges=self.conf_ranges)

    def __call__(self, kp0: Keypoints, kp1: Keypoints, allowed: np.ndarray | None = None, **context: Any) -> Matches:
        if len(kp0) == 0 or len(kp1) == 0:
            return Matches.empty()
        dist = distances(np.asarray(kp0.desc), np.asarray(kp1.desc), kp0.desc_kind)
        if allowed is not None:  # the VO's stereo stage gates matches to the epipolar band
            dist = np.where(allowed, dist, np.inf)
        j = dist.argmin(1)
        d = dist[np.arange(len(j)), j]
        i = np.flatnonzero(d <= self.conf["max_distance"])
        i = i[np.argsort(d[i], kind="stable")]  # closest claims first
        _, first = np.unique(j[i], return_index=True)
        i = np.sort(i[first])
        scores = 1.0 - d[i] / max(float(self.conf["max_distance"]), 1e-9)
        return Matches(np.stack([i, j[i]], 1).astype(np.int64), scores.astype(np.float32))
