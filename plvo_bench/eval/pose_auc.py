"""Relative pose from point matches and its AUC (the SuperGlue / glue-factory pose metric).

Per pair, the two frames' relative pose is estimated from the matcher's matches (all of
them, no score threshold) with one fixed robust estimator (:data:`ESTIMATOR`):

* pixels normalised by the GT intrinsics, ``cv2.findEssentialMat`` (five-point RANSAC on
  the identity camera, confidence 0.99999, inlier threshold ``RANSAC_PX`` px divided by the
  mean focal length), OpenCV's RNG seeded (``cv2.setRNGSeed``) before every pair;
* ``cv2.recoverPose`` on each essential matrix RANSAC returns (it may stack several); the
  one with the most cheirality inliers wins;
* fewer than 5 matches, or no essential matrix: the pair failed (error = infinity).

Error = max(rotation error, translation-direction error) in degrees against the GT relative
pose; the translation error is min(a, 180 - a) of the angle a between the directions (E
fixes t only up to sign). A pair without baseline (the GT translation below
``MIN_BASELINE_M``, e.g. two conditions of the same frame) has no translation direction:
it is not evaluable and left out. AUC@t = area under recall(error) from 0 to t, divided by
t, with the recall curve linearly interpolated between the sorted errors (glue-factory's
``pose_auc``); failed pairs count with an infinite error.
"""

from __future__ import annotations

import cv2
import numpy as np

RANSAC_PX = 1.0  # SuperGlue's / glue-factory's default inlier threshold (pixels)
RANSAC_CONF = 0.99999
AUC_DEG = (5.0, 10.0, 20.0)
MIN_BASELINE_M = 1e-6
MIN_MATCHES = 5
ESTIMATOR = (
    f"cv2.findEssentialMat RANSAC on intrinsics-normalised points (confidence {RANSAC_CONF}, "
    f"threshold {RANSAC_PX:g} px / mean focal), cv2.recoverPose on each candidate (most inliers wins), "
    "cv2.setRNGSeed(seed) per pair; < 5 matches or no E: failed (infinite error)"
)


def relative_gt(T_world_cam0: np.ndarray, T_world_cam1: np.ndarray) -> np.ndarray:
    """T_cam1_cam0: maps camera-0 points into camera 1 (``x1 = R x0 + t``)."""
    return np.linalg.inv(np.asarray(T_world_cam1, np.float64)) @ np.asarray(T_world_cam0, np.float64)


def rotation_error_deg(R: np.ndarray, R_gt: np.ndarray) -> float:
    c = (np.trace(np.asarray(R).T @ np.asarray(R_gt)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def translation_error_deg(t: np.ndarray, t_gt: np.ndarray) -> float:
    """Angle between the directions, sign-free (E knows t up to sign)."""
    a, b = np.asarray(t, np.float64).ravel(), np.asarray(t_gt, np.float64).ravel()
    c = float(a @ b) / max(float(np.linalg.norm(a) * np.linalg.norm(b)), 1e-300)
    e = float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))
    return min(e, 180.0 - e)


def estimate_relative_pose(
    xy0: np.ndarray, xy1: np.ndarray, K: np.ndarray, *, ransac_px: float = RANSAC_PX, seed: int = 0
) -> tuple[np.ndarray, np.ndarray] | None:
    """(R, t) of camera 1 relative to camera 0 from matched pixels (module doc), None when
    the estimator fails."""
    p0 = np.asarray(xy0, np.float64).reshape(-1, 2)
    p1 = np.asarray(xy1, np.float64).reshape(-1, 2)
    if len(p0) < MIN_MATCHES:
        return None
    K = np.asarray(K, np.float64)
    f, c = (K[0, 0] + K[1, 1]) / 2.0, K[:2, 2]
    n0 = (p0 - c) / np.array([K[0, 0], K[1, 1]])
    n1 = (p1 - c) / np.array([K[0, 0], K[1, 1]])
    cv2.setRNGSeed(int(seed))
    try:
        E, mask = cv2.findEssentialMat(n0, n1, np.eye(3), method=cv2.RANSAC, prob=RANSAC_CONF, threshold=ransac_px / f)
        if E is None or E.shape[0] < 3:
            return None
        best, out = -1, None
        for Ei in np.split(E[: 3 * (E.shape[0] // 3)], E.shape[0] // 3):
            n, R, t, _ = cv2.recoverPose(Ei, n0, n1, np.eye(3), mask=mask.copy())
            if n > best:
                best, out = n, (R, t.ravel())
        return out
    except cv2.error:  # degenerate input (e.g. all matches on one point): the estimator failed
        return None


def pose_error_deg(
    xy0: np.ndarray, xy1: np.ndarray, K: np.ndarray, T_1_0: np.ndarray, *, seed: int = 0
) -> float | None:
    """max(rotation, translation-direction) error in degrees; inf when the estimator
    fails; None when the GT pair has no baseline (not evaluable)."""
    T = np.asarray(T_1_0, np.float64)
    if np.linalg.norm(T[:3, 3]) < MIN_BASELINE_M:
        return None
    est = estimate_relative_pose(xy0, xy1, K, seed=seed)
    if est is None:
        return float("inf")
    R, t = est
    return max(rotation_error_deg(R, T[:3, :3]), translation_error_deg(t, T[:3, 3]))


def pose_auc(errors, thresholds=AUC_DEG) -> list[float]:
    """AUC per threshold (module doc) of per-pair errors (inf = failed); [] without pairs."""
    e = np.sort(np.asarray(errors, np.float64).ravel())
    n = len(e)
    if n == 0:
        return []
    out = []
    for t in thresholds:
        below = e[e < t]
        x = np.r_[0.0, below, t]
        r = np.r_[0.0, np.arange(1, len(below) + 1) / n, len(below) / n]
        out.append(float(np.sum((x[1:] - x[:-1]) * (r[1:] + r[:-1]) / 2.0) / t))
    return out


def pose_auc_ci(
    errors, thresholds=AUC_DEG, *, level: float = 0.95, n_boot: int = 2000, seed: int = 0
) -> list[list[float]] | None:
    """Percentile-bootstrap CI of each AUC, resampling pairs; None with < 2 pairs."""
    e = np.asarray(errors, np.float64).ravel()
    if len(e) < 2:
        return None
    idx = np.random.default_rng(seed).integers(0, len(e), size=(n_boot, len(e)))
    a = np.array([pose_auc(e[row], thresholds) for row in idx])
    alpha = (1.0 - level) / 2.0
    q = np.quantile(a, [alpha, 1.0 - alpha], axis=0)
    return [[float(q[0, k]), float(q[1, k])] for k in range(len(thresholds))]
