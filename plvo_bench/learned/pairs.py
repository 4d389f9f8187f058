"""Training pairs for the P-point and L-point networks, with GT labels.

Labels follow PROTOCOLS.md (glue-factory): positive = mutual nearest neighbour under the
max of both reprojection distances with d < 3 px; unmatched (dustbin) = one-way nearest
distance > 5 px or not visible in the other view; everything else ignored. Rendered
frames use :func:`plvo_bench.gt.correspondences.keypoint_match_labels` (depth + poses);
synthetic homography pairs use the same rule with the exact warp.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import cv2
import numpy as np

from ..gt.correspondences import keypoint_match_labels
from .dense import DenseFeatures
from .loss import IGNORE, UNMATCHED
from .lpoints import LPoints
from .synthetic import homography_pair, warp_points


@dataclass
class MatchPair:
    """One training example (numpy): keypoints (N, 2), scores (N,), descriptors (N, D),
    image_size (W, H), matches0/1 labels (index, -1 dustbin, -2 ignore)."""

    keypoints0: np.ndarray
    scores0: np.ndarray
    descriptors0: np.ndarray
    image_size0: tuple[int, int]
    keypoints1: np.ndarray
    scores1: np.ndarray
    descriptors1: np.ndarray
    image_size1: tuple[int, int]
    matches0: np.ndarray
    matches1: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def n_positive(self) -> int:
        return int((self.matches0 >= 0).sum())


def warp_match_labels(
    kpts0: np.ndarray,
    kpts1: np.ndarray,
    proj0: np.ndarray,
    valid0: np.ndarray,
    proj1: np.ndarray,
    valid1: np.ndarray,
    pos_px: float = 3.0,
    neg_px: float = 5.0,
    allowed: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Labels from exact warps: proj0 = kpts0 mapped into image 1 (valid0 = visible there),
    proj1 = kpts1 mapped into image 0. ``allowed`` (N, M) bool, optional: only these pairs
    may be partners (e.g. L-points on lines that coincide under the warp); the others
    count as infinitely far, for the positive and the dustbin rule alike."""
    N, M = len(kpts0), len(kpts1)
    m0, m1 = np.full(N, IGNORE, np.int64), np.full(M, IGNORE, np.int64)
    m0[~valid0], m1[~valid1] = UNMATCHED, UNMATCHED
    if N == 0 or M == 0:
        return np.full(N, UNMATCHED, np.int64), np.full(M, UNMATCHED, np.int64)
    d01 = np.where(valid0[:, None], np.linalg.norm(proj0[:, None] - kpts1[None], axis=-1), np.inf)
    d10 = np.where(valid1[None], np.linalg.norm(kpts0[:, None] - proj1[None], axis=-1), np.inf)
    if allowed is not None:
        d01 = np.where(allowed, d01, np.inf)
        d10 = np.where(allowed, d10, np.inf)
    d = np.maximum(d01, d10)
    m0[valid0 & (d01.min(1) > neg_px)] = UNMATCHED
    m1[valid1 & (d10.min(0) > neg_px)] = UNMATCHED
    nn0, nn1 = d.argmin(1), d.argmin(0)
    i = np.arange(N)
    pos = (nn1[nn0] == i) & (d[i, nn0] < pos_px)
    m0[pos], m1[nn0[pos]] = nn0[pos], i[pos]
    return m0, m1


def homography_labels(
    kpts0: np.ndarray, kpts1: np.ndarray, H: np.ndarray, size: tuple[int, int], **kw: Any
) -> tuple[np.ndarray, np.ndarray]:
    W, Hh = size

    def inside(p: np.ndarray) -> np.ndarray:
        return (p[:, 0] >= -0.5) & (p[:, 0] <= W - 0.5) & (p[:, 1] >= -0.5) & (p[:, 1] <= Hh - 0.5)

    p0, p1 = warp_points(kpts0, H), warp_points(kpts1, np.linalg.inv(H))
    return warp_match_labels(np.asarray(kpts0, float), np.asarray(kpts1, float), p0, inside(p0), p1, inside(p1), **kw)


def make_pair(
    a: DenseFeatures | LPoints,
    b: DenseFeatures | LPoints,
    size0: tuple[int, int],
    size1: tuple[int, int],
    m0: np.ndarray,
    m1: np.ndarray,
    **meta: Any,
) -> MatchPair:
    return MatchPair(
        a.keypoints,
        a.scores,
        a.descriptors,
        tuple(size0),
        b.keypoints,
        b.scores,
        b.descriptors,
        tuple(size1),
        m0,
        m1,
        dict(meta),
    )


def lsd_lines(image: np.ndarray, min_length: float = 10.0) -> np.ndarray:
    """OpenCV LSD segments (L, 4) longer than ``min_length`` (default synthetic detector)."""
    seg = cv2.createLineSegmentDetector().detect(image)[0]
    seg = np.zeros((0, 4)) if seg is None else seg.reshape(-1, 4).astype(np.float64)
    return seg[np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]) >= min_length]


def synthetic_pairs(
    n: int,
    seed: int,
    detector: Callable[[np.ndarray], DenseFeatures],
    kind: str = "points",
    width: int = 160,
    height: int = 120,
    strength: float = 0.12,
    lpoint_sampler: Callable[[np.ndarray, DenseFeatures], LPoints] | None = None,
    line_detector: Callable[[np.ndarray], np.ndarray] = lsd_lines,
) -> list[MatchPair]:
    """Homography pairs of textured images, labelled exactly. ``kind``: points | lines."""
    if kind not in ("points", "lines"):
        raise ValueError(f"synthetic_pairs: kind must be 'points' or 'lines', got {kind!r}")
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        img0, img1, H = homography_pair(rng, width, height, strength)
        f0, f1 = detector(img0), detector(img1)
        if kind == "points":
            a, b = f0, f1
        else:
            if lpoint_sampler is None:
                raise ValueError("synthetic_pairs(kind='lines') needs an lpoint_sampler")
            a, b = lpoint_sampler(line_detector(img0), f0), lpoint_sampler(line_detector(img1), f1)
        m0, m1 = homography_labels(a.keypoints, b.keypoints, H, (width, height))
        out.append(make_pair(a, b, (width, height), (width, height), m0, m1, seed=seed, index=k, source="homography"))
    return out


def depth_pose_pair(
    a: DenseFeatures | LPoints,
    b: DenseFeatures | LPoints,
    depth0: np.ndarray,
    T_world_0: np.ndarray,
    depth1: np.ndarray,
    T_world_1: np.ndarray,
    intr,
    ignore_mask0: np.ndarray | None = None,
    ignore_mask1: np.ndarray | None = None,
    **meta: Any,
) -> MatchPair:
    """A pair of rendered views (temporal or stereo: pass the right camera's pose and depth)
    labelled from depth + poses by :mod:`plvo_bench.gt.correspondences`."""
    lab = keypoint_match_labels(
        a.keypoints,
        b.keypoints,
        depth0,
        T_world_0,
        depth1,
        T_world_1,
        intr,
        ignore_mask_a=ignore_mask0,
        ignore_mask_b=ignore_mask1,
    )
    size = (intr.width, intr.height)
    return make_pair(a, b, size, size, lab.matches0, lab.matches1, source="depth_pose", **meta)
