"""Relative pose T_cur_ref from 2D-3D point and line correspondences.

1. Initialisation: RANSAC PnP on points (cv2.solvePnPRansac) when there are enough;
   otherwise (lines-only, or too few points) the candidates are the constant-velocity
   prediction and the identity, and the one with the lower robust line cost wins.
2. Joint robust refinement (scipy least_squares, Huber loss) over a left-multiplied se(3)
   increment on points (reprojection error) and lines (distance of the projected 3D
   endpoints to the observed infinite 2D line), with a shrinking gate schedule: each
   round keeps only correspondences whose residual is within the gate at the current pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares

from ..conventions import Intrinsics
from ..registry import merge_config
from .geometry import apply_increment, line_jacobian, line_residuals, point_jacobian, point_residuals

DEFAULT_CONF = {
    "pnp_min_points": 8,
    "pnp_reproj_px": 2.0,
    "pnp_iters": 100,
    "pnp_confidence": 0.999,
    "huber_px": 1.0,
    "gates_px": [20.0, 6.0, 2.5],
    "inlier_px": 2.5,
    "line_weight": 1.0,
    "max_nfev": 30,
    "analytic_jac": True,
    # RANSAC sampling seed (pose.ransac_seed). OpenCV's solvePnPRansac draws its minimal sets
    # from a generator of fixed seed that cv2.setRNGSeed does not reach, so the seed permutes the
    # correspondences instead: other minimal sets, same data. 0 = no permutation (the historic
    # bytes); k >= 1 = a "method null" rerun for `plvo-bench gate null`.
    "ransac_seed": 0,
}
# Both ends of every number (registry.check_range).
CONF_RANGES: dict[str, tuple[float, float]] = {
    "pnp_min_points": (4, 100_000),
    "pnp_reproj_px": (0.01, 1000.0),
    "pnp_iters": (1, 1_000_000),
    "pnp_confidence": (0.0, 1.0),
    "huber_px": (0.01, 1000.0),
    "gates_px": (0.01, 10_000.0),
    "inlier_px": (0.01, 1000.0),
    "line_weight": (0.0, 1000.0),
    "max_nfev": (1, 100_000),
    "ransac_seed": (0, 2**32 - 1),
}


@dataclass
class PoseResult:
    T_cur_ref: np.ndarray
    point_inliers: np.ndarray  # (Np,) bool
    line_inliers: np.ndarray  # (Nl,) bool
    cost: float
    used_pnp: bool


def _rt_to_T(rvec, tvec) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = np.asarray(tvec).ravel()
    return T


def pnp_ransac(K: Intrinsics, P: np.ndarray, uv: np.ndarray, T_guess: np.ndarray, c: dict):
    if len(P) < max(4, c["pnp_min_points"]):
        return None
    seed = int(c["ransac_seed"])
    if seed:
        order = np.random.default_rng(seed).permutation(len(P))
        P, uv = P[order], uv[order]
    rvec0 = cv2.Rodrigues(T_guess[:3, :3])[0]
    tvec0 = T_guess[:3, 3].reshape(3, 1).copy()
    ok, rvec, tvec, inl = cv2.solvePnPRansac(
        P.astype(np.float64),
        uv.astype(np.float64),
        K.K,
        None,
        rvec0,
        tvec0,
        useExtrinsicGuess=False,
        iterationsCount=int(c["pnp_iters"]),
        reprojectionError=float(c["pnp_reproj_px"]),
        confidence=float(c["pnp_confidence"]),
        flags=cv2.SOLVEPNP_EPNP,
    )
    if not ok or inl is None or len(inl) < max(4, c["pnp_min_points"]):
        return None
    return _rt_to_T(rvec, tvec)


def estimate_pose(
    K: Intrinsics,
    P: np.ndarray,
    uv: np.ndarray,
    L3: np.ndarray,
    l2: np.ndarray,
    T_pred: np.ndarray,
    conf: dict | None = None,
) -> PoseResult:
    """P (Np, 3) ref-frame points with observations uv (Np, 2) in cur; L3 (Nl, S, 3) ref-frame
    line points with observed normalised 2D lines l2 (Nl, 3) in cur; T_pred a prior T_cur_ref."""
    c = merge_config("pose", DEFAULT_CONF, conf, ranges=CONF_RANGES)
    T0 = pnp_ransac(K, P, uv, T_pred, c) if len(P) else None
    used_pnp = T0 is not None
    cands = [T0] if used_pnp else [T_pred, np.eye(4)]
    best = None
    for Ti in cands:
        r = _refine(K, P, uv, L3, l2, Ti, c)
        if best is None or (r.point_inliers.sum() + r.line_inliers.sum(), -r.cost) > (
            best.point_inliers.sum() + best.line_inliers.sum(),
            -best.cost,
        ):
            best = r
    best.used_pnp = used_pnp
    return best


def _refine(K, P, uv, L3, l2, T, c) -> PoseResult:
    w = float(c["line_weight"])
    cost = np.inf
    for gate in c["gates_px"]:
        rp = np.abs(point_residuals(T, K, P, uv)).max(axis=1) if len(P) else np.zeros(0)
        rl = np.abs(line_residuals(T, K, L3, l2)).max(axis=1) if len(L3) else np.zeros(0)
        sp, sl = rp <= gate, rl <= gate
        if sp.sum() * 2 + sl.sum() * 2 < 6:
            break
        Ps, uvs, Ls, ls = P[sp], uv[sp], L3[sl], l2[sl]

        def fun(x, T0=T, Ps=Ps, uvs=uvs, Ls=Ls, ls=ls):
            Tx = apply_increment(x, T0)
            parts = []
            if len(Ps):
                parts.append(point_residuals(Tx, K, Ps, uvs).ravel())
            if len(Ls):
                parts.append(w * line_residuals(Tx, K, Ls, ls).ravel())
            return np.concatenate(parts)

        def jac(x, T0=T, Ps=Ps, Ls=Ls, ls=ls):
            Tx = apply_increment(x, T0)
            parts = []
            if len(Ps):
                parts.append(point_jacobian(Tx, K, Ps))
            if len(Ls):
                parts.append(w * line_jacobian(Tx, K, Ls, ls))
            return np.concatenate(parts)

        # analytic Jacobian (left increment at the current pose): measured ~3x cheaper
        # per solve than 2-point finite differences (7 residual evaluations per Jacobian)
        sol = least_squares(
            fun,
            np.zeros(6),
            jac=jac if c["analytic_jac"] else "2-point",
            loss="huber",
            f_scale=float(c["huber_px"]),
            method="trf",
            x_scale=np.array([1e-2] * 3 + [1e-1] * 3),
            max_nfev=int(c["max_nfev"]),
        )
        T = apply_increment(sol.x, T)
        cost = float(sol.cost)
    rp = np.abs(point_residuals(T, K, P, uv)).max(axis=1) if len(P) else np.zeros(0)
    rl = np.abs(line_residuals(T, K, L3, l2)).max(axis=1) if len(L3) else np.zeros(0)
    return PoseResult(T, rp <= c["inlier_px"], rl <= c["inlier_px"], cost, False)
