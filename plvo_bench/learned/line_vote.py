"""Line matches from L-point matches (paper constraint 3): l_a matches l_b when most of
l_a's matched L-points are matched to L-points on l_b; resolved one-to-one.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from ..errors import ConfigError
from ..registry import merge_config

if TYPE_CHECKING:  # lpoints imports the dense-feature layer; the vote itself is numpy only
    from .lpoints import LPoints

DEFAULT_CONF: dict[str, Any] = {
    "min_support": 2,  # at least this many L-point matches between the two lines
    "majority": 0.5,  # votes(l_a, l_b) / matched L-points of l_a must exceed this
    "symmetric": False,  # also require the majority of l_b's matched L-points
    "assignment": "greedy",  # "greedy" (by votes, then ratio) or "hungarian" (max total votes)
    # 0 = off; else a fundamental matrix is fitted (RANSAC, this threshold in px) to all L-point
    # matches of the pair and the ones off it are dropped before voting. Tried because the wrong
    # line matches that survive a strict vote are confident ones (min_support 4 cut recall 70 ->
    # 23 % for +3 points of precision). Measured (results/vote_sweep_val): it does not pay either,
    # since L-points of one line match along the line, not point to point (1 px: a third of the
    # recall for ~1 point of precision). Off by default.
    "epipolar_px": 0.0,
}
CONF_RANGES: dict[str, tuple[float, float]] = {
    "min_support": (1, 1024),
    "majority": (0.0, 1.0),
    "epipolar_px": (0.0, 100.0),
}
MIN_EPIPOLAR_MATCHES = 15  # fewer L-point matches: no fundamental matrix is fitted (nothing dropped)


def epipolar_inliers(p0: np.ndarray, p1: np.ndarray, px: float, seed: int = 0) -> np.ndarray:
    """(K,) bool: the matched positions p0[k] <-> p1[k] that lie within ``px`` of the epipolar
    geometry of a fundamental matrix fitted to all of them (OpenCV RANSAC, seeded, so the
    same pair always gives the same answer). Fewer than MIN_EPIPOLAR_MATCHES matches or a
    degenerate fit: all kept, since there is no geometry to test them against."""
    keep = np.ones(len(p0), bool)
    if len(p0) < MIN_EPIPOLAR_MATCHES:
        return keep
    cv2.setRNGSeed(seed)
    F, mask = cv2.findFundamentalMat(
        np.asarray(p0, np.float64), np.asarray(p1, np.float64), cv2.FM_RANSAC, float(px), 0.999, 2000
    )
    if F is None or F.shape != (3, 3) or mask is None:
        return keep
    return mask.ravel().astype(bool)


def vote_matrix(
    line_index0: np.ndarray, line_index1: np.ndarray, lpoint_matches: np.ndarray, n_lines0: int, n_lines1: int
) -> np.ndarray:
    """(L0, L1) counts of L-point matches between each pair of lines."""
    votes = np.zeros((n_lines0, n_lines1), np.int64)
    m = np.asarray(lpoint_matches, dtype=np.int64).reshape(-1, 2)
    if len(m):
        np.add.at(votes, (np.asarray(line_index0)[m[:, 0]], np.asarray(line_index1)[m[:, 1]]), 1)
    return votes


def vote_line_matches(
    line_index0: np.ndarray,
    line_index1: np.ndarray,
    lpoint_matches: np.ndarray,
    n_lines0: int,
    n_lines1: int,
    allowed: np.ndarray | None = None,
    xy0: np.ndarray | None = None,
    xy1: np.ndarray | None = None,
    **config: Any,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """-> (matches (K, 2) int64, votes (K,), ratio (K,)) sorted by line index in image 0.

    ``allowed`` (L0, L1) bool, optional: line pairs the geometry permits (e.g. the stereo
    epipolar gate). L-point matches between other pairs are dropped *before* voting, so
    they neither win nor dilute the majority of a line's admissible votes. ``xy0`` / ``xy1``
    (Q, 2): the L-points' pixel positions, needed when ``epipolar_px`` > 0."""
    c = merge_config("line_vote config", DEFAULT_CONF, config, ranges=CONF_RANGES)
    if c["epipolar_px"] > 0:
        if xy0 is None or xy1 is None:
            raise ConfigError("line_vote config: key 'epipolar_px' > 0 needs the L-points' positions (xy0, xy1)")
        m = np.asarray(lpoint_matches, dtype=np.int64).reshape(-1, 2)
        lpoint_matches = m[epipolar_inliers(np.asarray(xy0)[m[:, 0]], np.asarray(xy1)[m[:, 1]], c["epipolar_px"])]
    votes = vote_matrix(line_index0, line_index1, lpoint_matches, n_lines0, n_lines1)
    if allowed is not None:
        allowed = np.asarray(allowed, bool)
        if allowed.shape != votes.shape:
            raise ValueError(f"line_vote: allowed has shape {allowed.shape}, expected {votes.shape}")
        votes = np.where(allowed, votes, 0)
    ratio0 = votes / np.maximum(votes.sum(1, keepdims=True), 1)
    ratio1 = votes / np.maximum(votes.sum(0, keepdims=True), 1)
    ok = (votes >= c["min_support"]) & (ratio0 > c["majority"])
    if c["symmetric"]:
        ok &= ratio1 > c["majority"]
    ii, jj = np.nonzero(ok)
    if c["assignment"] == "greedy":
        order = np.lexsort((-ratio0[ii, jj], -votes[ii, jj]))  # votes first, ratio breaks ties
        used0, used1, keep = set(), set(), []
        for k in order:
            if ii[k] not in used0 and jj[k] not in used1:
                used0.add(ii[k])
                used1.add(jj[k])
                keep.append(k)
        ii, jj = ii[keep], jj[keep]
    elif c["assignment"] == "hungarian":
        if len(ii):
            w = np.where(ok, votes + ratio0, 0.0)  # ratio (< 1) only breaks ties in votes
            r, col = linear_sum_assignment(-w)
            sel = ok[r, col]
            ii, jj = r[sel], col[sel]
    else:
        raise ConfigError(
            f"line_vote config: key 'assignment': expected 'greedy' or 'hungarian', got {c['assignment']!r}"
        )
    o = np.argsort(ii, kind="stable")
    ii, jj = ii[o], jj[o]
    return np.stack([ii, jj], 1).astype(np.int64).reshape(-1, 2), votes[ii, jj], ratio0[ii, jj]


def vote_score(votes: np.ndarray, ratio: np.ndarray) -> np.ndarray:
    """A line match's score from its vote support, in (0, 1), higher = more confident: more
    supporting L-point matches always rank higher, the majority share breaks ties
    (support = votes + ratio, ratio in (0, 1] when votes > 0; score = support / (1 + support)).
    The leaderboard ranks matches by it (PR curve, AP); the pose solver does not read it."""
    s = np.asarray(votes, np.float64) + np.asarray(ratio, np.float64)
    return (s / (1.0 + s)).astype(np.float32)


def vote_lpoints(
    q0: LPoints, q1: LPoints, lpoint_matches: np.ndarray, n_lines0: int, n_lines1: int, allowed=None, **config: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`vote_line_matches` for two images' :class:`~.lpoints.LPoints` (their line
    indices and positions): the one call both L-point matchers make."""
    return vote_line_matches(
        q0.line_index, q1.line_index, lpoint_matches, n_lines0, n_lines1, allowed, q0.keypoints, q1.keypoints, **config
    )
