"""Small geometric pieces of the VO: pose increments, point/line residuals, 3D line fit."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..conventions import Intrinsics, transform


def apply_increment(x: np.ndarray, T0: np.ndarray) -> np.ndarray:
    """Left-multiplied increment: T = [R(w) | v] @ T0 with x = (w (rotation vector), v)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(x[:3]).as_matrix()
    T[:3, 3] = x[3:6]
    return T @ T0


ORTHO_TOL = 1e-9  # |R^T R - I| above which nearest_pose re-projects a rotation


def nearest_pose(T: np.ndarray, tol: float = ORTHO_TOL) -> np.ndarray:
    """``T`` with its rotation block replaced by the nearest rotation (SVD projection) once
    it is more than ``tol`` off SO(3); a rotation within ``tol`` is returned bit for bit.

    The VO composes poses frame after frame, and while tracking is lost it extrapolates
    ``T_last @ (T_prev^-1 @ T_last)``, where :func:`invert` takes ``R^T`` for ``R^-1``: a
    rotation that is off SO(3) by e then comes back off by ~2.4 e per frame (measured on a
    fog drive: 4e-16 at frame 0, 7e-5 at frame 30, det 1e9 at frame 59, then overflow and a
    crash). Only drifted rotations are touched because lines-only VO is chaotic at rounding
    level (projecting every pose, 1e-16 changes, moved one 32-frame lines-only trajectory by
    7 m), and tracked poses never drift: they are products of two rotations."""
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() <= tol and np.linalg.det(R) > 0:  # a reflection is no pose either
        return np.asarray(T, dtype=np.float64)
    U, _, Vt = np.linalg.svd(R)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    out = np.array(T, dtype=np.float64, copy=True)
    out[:3, :3] = U @ D @ Vt
    return out


def point_residuals(T_cur_ref: np.ndarray, K: Intrinsics, P_ref: np.ndarray, uv_cur: np.ndarray) -> np.ndarray:
    """(N, 2) reprojection residuals in pixels; points behind the camera get a large value."""
    pc = transform(T_cur_ref, P_ref)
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
    pc = transform(T_cur_ref, L_ref.reshape(-1, 3))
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
    ``min_inliers`` points agree. One line of :func:`fit_lines_3d`."""
    S = len(P)
    if S < max(2, min_inliers):
        return None
    tol = np.broadcast_to(np.asarray(inlier_tol, dtype=np.float64), (S,))
    c, d, keep, ok = fit_lines_3d(np.asarray(P, np.float64)[None], tol[None], np.ones((1, S), bool), min_inliers)
    return (c[0], d[0], keep[0]) if ok[0] else None


def _masked_fit(P: np.ndarray, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centroid (N, 3) and principal direction (N, 3) of the kept points of each line."""
    w = keep[..., None].astype(np.float64)
    c = (P * w).sum(1) / np.maximum(w.sum(1), 1.0)
    X = (P - c[:, None]) * w  # dropped points contribute nothing to the scatter
    _, _, vt = np.linalg.svd(X, full_matrices=False)
    return c, vt[:, 0]


def _residuals(P, c, d):
    diff = P - c[:, None]
    return np.linalg.norm(diff - np.einsum("nsk,nk->ns", diff, d)[..., None] * d[:, None], axis=2)


def fit_lines_3d(P: np.ndarray, tol: np.ndarray, valid: np.ndarray, min_inliers: int):
    """Batched :func:`fit_line_3d` (one vectorised pass instead of a Python loop per line).

    ``P`` (N, S, 3) sample points per line, ``tol`` (N, S) inlier tolerances, ``valid``
    (N, S) which samples exist. Returns centroids (N, 3), unit directions (N, 3), inlier
    masks (N, S) and ``ok`` (N,) (lines where at least ``min_inliers`` points agree).
    """
    N, S, _ = P.shape
    P = np.where(valid[..., None], P, 0.0)
    tol = np.where(valid, tol, -1.0)  # a missing sample is never an inlier
    i, j = np.triu_indices(S, 1)
    d = P[:, j] - P[:, i]  # (N, H, 3) hypotheses through every pair of samples
    nd = np.linalg.norm(d, axis=2)
    good = (nd > 1e-9) & valid[:, i] & valid[:, j]
    d = d / np.maximum(nd, 1e-12)[..., None]
    diff = P[:, None, :, :] - P[:, i][:, :, None, :]  # (N, H, S, 3)
    along = np.einsum("nhsk,nhk->nhs", diff, d)
    dist = np.linalg.norm(diff - along[..., None] * d[:, :, None, :], axis=3)
    inl = dist <= tol[:, None, :]
    count = np.where(good, inl.sum(2), -1)
    if count.shape[1] == 0:
        z = np.zeros((N, 3))
        return z, z, np.zeros((N, S), bool), np.zeros(N, bool)
    best = count.argmax(1)
    ok = count[np.arange(N), best] >= min_inliers
    keep = inl[np.arange(N), best] & ok[:, None]
    # refit on the inliers, re-select once more (same rule as the one-line version)
    c, dirn = _masked_fit(P, keep)
    go = ok.copy()
    for it in range(2):
        new = (_residuals(P, c, dirn) <= tol) & valid
        go &= (new.sum(1) >= min_inliers) & np.any(new != keep, axis=1)
        keep = np.where(go[:, None], new, keep)
        if it == 0 and go.any():
            c2, d2 = _masked_fit(P, keep)
            c, dirn = np.where(go[:, None], c2, c), np.where(go[:, None], d2, dirn)
    ok &= keep.sum(1) >= min_inliers
    return c, dirn, keep, ok


def closest_on_lines_to_rays(c: np.ndarray, d: np.ndarray, rays: np.ndarray) -> np.ndarray:
    """Points of the 3D lines (c, d) (N, 3) closest to the camera rays through the origin
    with directions ``rays`` (N, 3): the 2x2 normal equations of min |c + s d - t r|."""
    r = rays / np.linalg.norm(rays, axis=-1, keepdims=True)
    a, b, e = (d * d).sum(-1), (d * r).sum(-1), (r * r).sum(-1)
    den = a * e - b * b
    s = (b * (r * c).sum(-1) - e * (d * c).sum(-1)) / np.where(np.abs(den) < 1e-12, 1.0, den)
    return np.where((np.abs(den) < 1e-12)[..., None], c, c + s[..., None] * d)


def _proj_jac(K: Intrinsics, pc: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Projection (u, v) of camera points pc (N, 3) and d(u, v)/d(left se(3) increment) (N, 2, 6)."""
    x, y, z = pc[:, 0], pc[:, 1], pc[:, 2]
    zs = np.where(z > 1e-6, z, 1e-6)
    u, v = K.fx * x / zs + K.cx, K.fy * y / zs + K.cy
    dproj = np.zeros((len(pc), 2, 3))
    dproj[:, 0, 0], dproj[:, 0, 2] = K.fx / zs, -K.fx * x / zs**2
    dproj[:, 1, 1], dproj[:, 1, 2] = K.fy / zs, -K.fy * y / zs**2
    # p' = R(w) p + v at w = v = 0: dp'/dw = -[p]_x, dp'/dv = I
    dp = np.zeros((len(pc), 3, 6))
    dp[:, 0, 1], dp[:, 0, 2] = z, -y
    dp[:, 1, 0], dp[:, 1, 2] = -z, x
    dp[:, 2, 0], dp[:, 2, 1] = y, -x
    dp[:, :, 3:] = np.eye(3)
    return u, v, np.einsum("nij,njk->nik", dproj, dp)


def point_jacobian(T_cur_ref: np.ndarray, K: Intrinsics, P_ref: np.ndarray) -> np.ndarray:
    """(2N, 6) Jacobian of ``point_residuals(...).ravel()`` w.r.t. a left increment at T_cur_ref
    (exact at increment 0; the solver's small increments make it a good approximation)."""
    pc = transform(T_cur_ref, P_ref)
    _, _, J = _proj_jac(K, pc)
    J[pc[:, 2] <= 1e-6] = 0.0  # constant penalty behind the camera
    return J.reshape(-1, 6)


def line_jacobian(T_cur_ref: np.ndarray, K: Intrinsics, L_ref: np.ndarray, lines_cur: np.ndarray) -> np.ndarray:
    """(N*S, 6) Jacobian of ``line_residuals(...).ravel()`` (see :func:`point_jacobian`)."""
    n, s, _ = L_ref.shape
    pc = transform(T_cur_ref, L_ref.reshape(-1, 3))
    _, _, J = _proj_jac(K, pc)
    l = np.repeat(lines_cur, s, axis=0)
    Jl = l[:, 0, None] * J[:, 0] + l[:, 1, None] * J[:, 1]
    Jl[pc[:, 2] <= 1e-6] = 0.0
    return Jl
