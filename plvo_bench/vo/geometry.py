"""Small geometric pieces of the VO: pose increments, point/line residuals, 3D line fit."""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..conventions import Intrinsics


def apply_increment(x: np.ndarray, T0: np.ndarray) -> np.ndarray:
    """Left-multiplied increment: T = [R(w) | v] @ T0 with x = (w (rotation vector), v)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(x[:3]).as_matrix()
    T[:3, 3] = x[3:6]
    return T @ T0


def transform_points(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ T[:3, :3].T + T[:3, 3]


def point_residuals(T_cur_ref: np.ndarray, K: Intrinsics, P_ref: np.ndarray, uv_cur: np.ndarray) -> np.ndarray:
    """(N, 2) reprojection residuals in pixels; points behind the camera get a large value."""
    pc = transform_points(T_cur_ref, P_ref)
    z = pc[:, 2]
    zs = np.where(z > 1e-6, z, 1e-6)
    r = np.stack([K.fx * pc[:, 0] / zs + K.cx - uv_cur[:, 0], K.fy * pc[:, 1] / zs + K.cy - uv_cur[:, 1]], 1)
    r[z <= 1e-6] = 1e3
    return r


def segment_lines(segments: np.ndarray) -> np.ndarray:
    """(L, 4) segments -> (L, 3) homogeneous infinite lines (a, b, c), a^2 + b^2 = 1."""
    p = np.concatenate([segments[:, :2], np.ones((len(segments), 1))], 1).astype(np.float64)
    q = np.concatenate([segments[:, 2:], np.ones((len(segments), 1))], 1).astype(np.float64)
    l = np.cross(p, q)
    return l / np.maximum(np.linalg.norm(l[:, :2], axis=1, keepdims=True), 1e-12)


def line_residuals(T_cur_ref: np.ndarray, K: Intrinsics, L_ref: np.ndarray, lines_cur: np.ndarray) -> np.ndarray:
    """Line term: signed distances (pixels) of the projected 3D line points to the observed 2D line.

    ``L_ref`` (N, S, 3): S points on each 3D line (endpoints, optionally samples) in the
    reference camera frame; ``lines_cur`` (N, 3) normalised homogeneous 2D lines in the
    current image. Zero for an exact correspondence at the true pose, whatever part of the
    line the current segment covers (it is an infinite-line distance).
    """
    n, s, _ = L_ref.shape
    pc = transform_points(T_cur_ref, L_ref.reshape(-1, 3))
    z = pc[:, 2]
    zs = np.where(z > 1e-6, z, 1e-6)
    u = K.fx * pc[:, 0] / zs + K.cx
    v = K.fy * pc[:, 1] / zs + K.cy
    l = np.repeat(lines_cur, s, axis=0)
    r = l[:, 0] * u + l[:, 1] * v + l[:, 2]
    r[z <= 1e-6] = 1e3
    return r.reshape(n, s)


def fit_line_3d(P: np.ndarray, inlier_tol, min_inliers: int):
    """Robust 3D line through points P (S, 3): exhaustive two-point hypotheses (S is small,
    ~10 samples per segment, so this is deterministic RANSAC), the one with the most
    points within ``inlier_tol`` (scalar or per point (S,)) wins, then an SVD refit on its
    inliers. Returns (centroid, unit direction, inlier mask) or None when fewer than
    ``min_inliers`` points agree."""
    S = len(P)
    if S < max(2, min_inliers):
        return None
    tol = np.broadcast_to(np.asarray(inlier_tol, dtype=np.float64), (S,))
    i, j = np.triu_indices(S, 1)
    d = P[j] - P[i]
    nd = np.linalg.norm(d, axis=1)
    good = nd > 1e-9
    i, d = i[good], d[good] / nd[good, None]
    diff = P[None, :, :] - P[i][:, None, :]  # (H, S, 3)
    along = np.einsum("hsk,hk->hs", diff, d)
    dist = np.linalg.norm(diff - along[..., None] * d[:, None, :], axis=2)
    count = (dist <= tol[None]).sum(1)
    if len(count) == 0 or count.max() < min_inliers:
        return None
    keep = dist[int(np.argmax(count))] <= tol
    for _ in range(2):  # refit on the inliers, re-select once more
        c = P[keep].mean(0)
        _, _, vt = np.linalg.svd(P[keep] - c, full_matrices=False)
        dirn = vt[0]
        diff1 = P - c
        res = np.linalg.norm(diff1 - np.outer(diff1 @ dirn, dirn), axis=1)
        new_keep = res <= tol
        if new_keep.sum() < min_inliers or np.array_equal(new_keep, keep):
            break
        keep = new_keep
    if keep.sum() < min_inliers:
        return None
    return c, dirn, keep


def closest_on_line_to_ray(c: np.ndarray, d: np.ndarray, ray: np.ndarray) -> np.ndarray:
    """Point of the 3D line (c, d) closest to the camera ray through the origin with direction ``ray``."""
    r = ray / np.linalg.norm(ray)
    # minimise |c + s d - t r|: 2x2 normal equations
    a, b, e = d @ d, d @ r, r @ r
    w = c
    den = a * e - b * b
    if abs(den) < 1e-12:
        return c
    s = (b * (r @ w) - e * (d @ w)) / den
    return c + s * d
