"""3D points and 3D lines from the rectified stereo pair (left camera frame).

Two back ends, chosen by ``stereo.method``:

``sparse`` (default)
    Detect the same features in the right image and match them under the rectified
    epipolar gate (same row +- ``row_tol`` px, disparity in [d_min, d_max]); point
    disparities are refined to sub-pixel by a 1-D SAD search + parabola fit. Lines are
    matched left-right with the method's line matcher under a row-overlap/disparity gate;
    each left sample point gets its disparity from the right *infinite* line at its row.
``sgbm``
    OpenCV StereoSGBM disparity map, sampled at keypoints and line samples.

Why sparse by default (measured, 640x480, 2 cores; see the report in tests/bench): SGBM costs
several times the whole sparse stereo stage and is least reliable exactly at the
depth edges where lines sit.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..conventions import StereoRig
from ..features.types import Keypoints, Lines, sample_segments
from .geometry import closest_on_lines_to_rays, fit_lines_3d, segment_lines

DEFAULT_STEREO = {"method": "sparse", "row_tol": 1.0, "d_min": 1.0, "d_max": 128.0, "subpixel": True,
                  "patch": 5, "line_samples": 10, "line_min_angle_deg": 12.0, "line_max_depth": 40.0,
                  "max_depth": 60.0, "line_min_inliers": 5, "line_row_overlap": 0.5,
                  "sgbm_num_disparities": 128, "sgbm_block": 5}


@dataclass
class StereoPoints:
    P: np.ndarray  # (N, 3) left-camera coordinates, NaN where invalid
    valid: np.ndarray  # (N,) bool


@dataclass
class StereoLines:
    P: np.ndarray  # (L, 2, 3) 3D endpoints in the left camera frame, NaN where invalid
    valid: np.ndarray  # (L,) bool


class SparseStereo:
    def __init__(self, rig: StereoRig, conf: dict):
        self.rig, self.c = rig, conf

    # ------------------------------------------------------------------ points
    def points(self, left: np.ndarray, right: np.ndarray, kl: Keypoints, kr: Keypoints, matcher) -> StereoPoints:
        n = len(kl)
        P = np.full((n, 3), np.nan)
        valid = np.zeros(n, bool)
        if n == 0 or len(kr) == 0:
            return StereoPoints(P, valid)
        c = self.c
        dv = np.abs(kl.xy[:, None, 1] - kr.xy[None, :, 1])
        du = kl.xy[:, None, 0] - kr.xy[None, :, 0]
        allowed = (dv <= c["row_tol"]) & (du >= c["d_min"]) & (du <= c["d_max"])
        m = matcher(kl, kr, allowed=allowed, image0=left, image1=right)
        if len(m) == 0:
            return StereoPoints(P, valid)
        i, j = m.idx[:, 0], m.idx[:, 1]
        d = (kl.xy[i, 0] - kr.xy[j, 0]).astype(np.float64)
        if c["subpixel"]:
            d = refine_disparity(left, right, kl.xy[i].astype(np.float64), d, c["patch"])
        ok = np.isfinite(d) & (d >= c["d_min"])
        z = self.rig.depth_from_disparity(np.where(ok, d, 0.0))
        ok &= (z > 0) & (z <= c["max_depth"])
        P[i[ok]] = self.rig.intrinsics.unproject(kl.xy[i[ok]], z[ok])
        valid[i[ok]] = True
        return StereoPoints(P, valid)

    # ------------------------------------------------------------------ lines
    def lines(self, left: np.ndarray, right: np.ndarray, ll: Lines, lr: Lines, matcher) -> StereoLines:
        n = len(ll)
        out = StereoLines(np.full((n, 2, 3), np.nan), np.zeros(n, bool))
        if n == 0 or len(lr) == 0:
            return out
        c = self.c
        sl, sr = ll.segments.astype(np.float64), lr.segments.astype(np.float64)
        hr = segment_lines(sr)
        # row overlap of the vertical extents, relative to the left segment's extent
        lo_l, hi_l = np.minimum(sl[:, 1], sl[:, 3]), np.maximum(sl[:, 1], sl[:, 3])
        lo_r, hi_r = np.minimum(sr[:, 1], sr[:, 3]), np.maximum(sr[:, 1], sr[:, 3])
        ov = (np.minimum(hi_l[:, None], hi_r[None]) - np.maximum(lo_l[:, None], lo_r[None]))
        ov = ov / np.maximum(hi_l - lo_l, 1e-6)[:, None]
        mid = (sl[:, :2] + sl[:, 2:]) / 2
        with np.errstate(divide="ignore", invalid="ignore"):
            ur = -(hr[None, :, 1] * mid[:, None, 1] + hr[None, :, 2]) / hr[None, :, 0]
        dmid = mid[:, None, 0] - ur
        allowed = (ov >= c["line_row_overlap"]) & (dmid >= c["d_min"]) & (dmid <= c["d_max"])
        allowed &= _not_horizontal(ll, c["line_min_angle_deg"])[:, None]
        m = matcher(ll, lr, allowed=allowed, image0=left, image1=right)
        if len(m) == 0:
            return out
        i, j = m.idx[:, 0], m.idx[:, 1]
        # every matched left line at once: sample it, read each sample's disparity off the
        # right *infinite* line at the sample's row (within the right segment's rows)
        pts = sample_segments(sl[i], c["line_samples"])  # (K, S, 2)
        h = hr[j]
        okh = np.abs(h[:, 0]) >= 1e-6
        with np.errstate(divide="ignore", invalid="ignore"):
            ur = -(h[:, None, 1] * pts[..., 1] + h[:, None, 2]) / np.where(okh, h[:, 0], 1.0)[:, None]
        d = pts[..., 0] - ur
        ok = (d >= c["d_min"]) & (d <= c["d_max"]) & okh[:, None]
        ok &= (pts[..., 1] >= lo_r[j, None] - 2) & (pts[..., 1] <= hi_r[j, None] + 2)
        P, valid = lift_lines(self.rig, sl[i], pts, np.where(ok, d, 1.0), ok, c)
        out.P[i[valid]], out.valid[i[valid]] = P[valid], True
        return out


class SGBMStereo(SparseStereo):
    """Dense SGBM disparity, sampled at features. Kept for comparison (see module doc)."""

    def __init__(self, rig: StereoRig, conf: dict):
        super().__init__(rig, conf)
        nd = int(np.ceil(conf["sgbm_num_disparities"] / 16) * 16)
        b = int(conf["sgbm_block"])
        self._sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=nd, blockSize=b, P1=8 * b * b,
                                           P2=32 * b * b, uniquenessRatio=10, speckleWindowSize=50,
                                           speckleRange=2, mode=cv2.STEREO_SGBM_MODE_SGBM)
        self._cache = (None, None)

    def disparity(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        if self._cache[0] is not left:
            self._cache = (left, self._sgbm.compute(left, right).astype(np.float32) / 16.0)
        return self._cache[1]

    def _sample(self, disp, xy):
        h, w = disp.shape
        u = np.clip(np.rint(xy[:, 0]).astype(int), 0, w - 1)
        v = np.clip(np.rint(xy[:, 1]).astype(int), 0, h - 1)
        return disp[v, u].astype(np.float64)

    def points(self, left, right, kl, kr, matcher) -> StereoPoints:
        n = len(kl)
        d = self._sample(self.disparity(left, right), kl.xy) if n else np.zeros(0)
        ok = d >= self.c["d_min"]
        z = self.rig.depth_from_disparity(np.where(ok, d, 0.0))
        ok &= (z > 0) & (z <= self.c["max_depth"])
        P = np.full((n, 3), np.nan)
        P[ok] = self.rig.intrinsics.unproject(kl.xy[ok], z[ok])
        return StereoPoints(P, ok)

    def lines(self, left, right, ll, lr, matcher) -> StereoLines:
        n = len(ll)
        out = StereoLines(np.full((n, 2, 3), np.nan), np.zeros(n, bool))
        disp = self.disparity(left, right)
        good = np.where(_not_horizontal(ll, self.c["line_min_angle_deg"]))[0] if n else np.zeros(0, np.int64)
        if len(good) == 0:
            return out
        segs = ll.segments[good].astype(np.float64)
        pts = sample_segments(segs, self.c["line_samples"])
        d = self._sample(disp, pts.reshape(-1, 2)).reshape(pts.shape[:2])
        ok = d >= self.c["d_min"]
        P, valid = lift_lines(self.rig, segs, pts, np.where(ok, d, 1.0), ok, self.c)
        out.P[good[valid]], out.valid[good[valid]] = P[valid], True
        return out


def _not_horizontal(lines: Lines, min_angle_deg: float) -> np.ndarray:
    # Near-horizontal lines are parallel to the baseline: their disparity is unobservable.
    a = lines.angles
    return np.minimum(a, np.pi - a) >= np.radians(min_angle_deg)


def lift_lines(rig: StereoRig, segs: np.ndarray, pts: np.ndarray, d: np.ndarray, ok: np.ndarray,
               c: dict) -> tuple[np.ndarray, np.ndarray]:
    """Sampled pixels + disparities -> robust 3D lines -> 3D endpoints, all lines at once.

    ``segs`` (K, 4) left segments, ``pts`` (K, S, 2) their samples, ``d`` (K, S)
    disparities, ``ok`` (K, S) usable samples. Returns endpoints (K, 2, 3) (rays through
    the segment's endpoints meet the fitted line) and ``valid`` (K,)."""
    K_, S = ok.shape
    if K_ == 0:
        return np.zeros((0, 2, 3)), np.zeros(0, bool)
    K = rig.intrinsics
    z = rig.depth_from_disparity(np.where(ok, d, 1.0).reshape(-1)).reshape(K_, S)
    P = K.unproject(pts.reshape(-1, 2), z.reshape(-1)).reshape(K_, S, 3)
    # tolerance: 3 sigma of the depth error for a 0.5 px disparity error, at least 2 cm
    tol = np.maximum(0.02, 3.0 * z ** 2 / (K.fx * rig.baseline) * 0.5)
    cen, dirn, keep, valid = fit_lines_3d(P, tol, ok, c["line_min_inliers"])
    valid &= ok.sum(1) >= c["line_min_inliers"]
    zk = np.where(keep, z, np.nan)
    with np.errstate(all="ignore"):
        med = np.nanmedian(np.where(valid[:, None], zk, 1.0), axis=1)
    valid &= med <= c["line_max_depth"]
    rays = K.unproject(segs.reshape(-1, 2), np.ones(2 * K_)).reshape(K_, 2, 3)
    ends = closest_on_lines_to_rays(np.repeat(cen[:, None], 2, 1), np.repeat(dirn[:, None], 2, 1), rays)
    valid &= np.all(ends[..., 2] > 0.1, axis=1)
    return ends, valid


def lift_line(rig: StereoRig, seg: np.ndarray, pts: np.ndarray, d: np.ndarray, c: dict):
    """One line of :func:`lift_lines`: endpoints (2, 3) or None."""
    if len(pts) < c["line_min_inliers"]:
        return None
    P, valid = lift_lines(rig, np.asarray(seg, np.float64)[None], np.asarray(pts, np.float64)[None],
                          np.asarray(d, np.float64)[None], np.ones((1, len(pts)), bool), c)
    return P[0] if valid[0] else None


def refine_disparity(left: np.ndarray, right: np.ndarray, xy: np.ndarray, d: np.ndarray, patch: int,
                     radius: int = 2) -> np.ndarray:
    """Sub-pixel disparity: SAD of a (2p+1)^2 patch over integer shifts +-radius around the
    matched disparity, parabola through the best cost and its neighbours. NaN if the
    minimum lies on the search border (the descriptor match was off)."""
    h, w = left.shape
    p = patch
    u = np.rint(xy[:, 0]).astype(int)
    v = np.rint(xy[:, 1]).astype(int)
    d0 = np.rint(d).astype(int)
    shifts = np.arange(-radius, radius + 1)
    ok = (u - p >= 0) & (u + p < w) & (v - p >= 0) & (v + p < h)
    ok &= (u - d0 - radius - p >= 0) & (u - d0 + radius + p < w)
    out = np.full(len(d), np.nan)
    if not ok.any():
        return out
    idx = np.where(ok)[0]
    off = np.arange(-p, p + 1)
    rows = v[idx, None, None] + off[None, :, None]
    cols = u[idx, None, None] + off[None, None, :]
    L = left[rows, cols].astype(np.int32)
    cost = np.empty((len(idx), len(shifts)))
    for k, s in enumerate(shifts):
        R = right[rows, cols - d0[idx, None, None] - s].astype(np.int32)
        cost[:, k] = np.abs(L - R).sum(axis=(1, 2))
    b = np.argmin(cost, axis=1)
    inner = (b > 0) & (b < len(shifts) - 1)
    bi = np.clip(b, 1, len(shifts) - 2)
    r = np.arange(len(idx))
    c0, c1, c2 = cost[r, bi - 1], cost[r, bi], cost[r, bi + 1]
    den = c0 - 2 * c1 + c2
    frac = np.where(den > 0, 0.5 * (c0 - c2) / np.where(den > 0, den, 1), 0.0)
    res = d0[idx] + shifts[bi] + np.clip(frac, -0.5, 0.5)
    out[idx] = np.where(inner, res, np.nan)
    return out


def make_stereo(rig: StereoRig, conf: dict) -> SparseStereo:
    c = {**DEFAULT_STEREO, **(conf or {})}
    if c["method"] == "sparse":
        return SparseStereo(rig, c)
    if c["method"] == "sgbm":
        return SGBMStereo(rig, c)
    raise ValueError(f"stereo.method: expected 'sparse' or 'sgbm', got {c['method']!r}")
