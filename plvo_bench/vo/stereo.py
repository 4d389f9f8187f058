"""3D points and 3D lines from the rectified stereo pair (left camera frame).

Two back ends, chosen by ``stereo.method``:

``sparse`` (default)
    Points: detect the same features in the right image and match them under the
    rectified epipolar gate (same row +- ``row_tol`` px, disparity in [d_min, d_max]; only
    candidate pairs on the same rows are compared, :func:`epipolar_pairs`); disparities are
    refined to sub-pixel by a 1-D SAD search + parabola fit.
    Lines (``line_stereo``):

    * ``match`` (default): detect + describe right lines, match them left-right with the
      method's line matcher under a row-overlap/disparity gate; each left sample point gets
      its disparity from the right *infinite* line at its row; one batched robust 3D fit.
    * ``search``: no line detection in the right image. Each left line is sampled at
      integer rows, each sample's disparity found by a coarse-to-fine SAD row search with a
      uniqueness test, and a robust 3D line fitted to the samples. Measured on the default
      scenario (640x480, clear, 2 cores, 30 frames): it saves the right image's LSD + LBD
      (~40 ms CPU per frame) and triangulates ~48 % of the left lines instead of ~34 %, but
      the extra lines are poor (median endpoint error 0.96 m vs 0.29 m on the lines both
      triangulate, where the two agree) and VO ATE gets worse (both 0.17 m vs 0.094 m,
      lines-only 0.58 m vs 0.24 m). On 10 frames and on the synthetic tests it was better;
      kept as an option until a filter for its bad lines (silhouette edges?) is found.
``sgbm``
    OpenCV StereoSGBM disparity map, sampled at keypoints and line samples.

Why sparse by default: SGBM costs several times the whole sparse stereo stage and is
least reliable exactly at the depth edges where lines sit.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..conventions import StereoRig
from ..features.types import Keypoints, Lines, sample_segments
from ..matching.nn import sparse_nn_match
from ..matching.points import MutualNN
from ..matching.types import Matches
from ..registry import merge_config
from .geometry import closest_on_lines_to_rays, fit_lines_3d, segment_lines

DEFAULT_CONF = {
    "method": "sparse",
    "row_tol": 1.0,
    "d_min": 1.0,
    "d_max": 128.0,
    "subpixel": True,
    "patch": 5,
    "line_samples": 10,
    "line_min_angle_deg": 12.0,
    "line_max_depth": 40.0,
    "max_depth": 60.0,
    "line_min_inliers": 5,
    "line_row_overlap": 0.5,
    "sgbm_num_disparities": 128,
    "sgbm_block": 5,
    # lines: "match" = detect + describe right lines and match them (default:
    # most accurate), "search" = row search in the right image, no right-image
    # line detection (faster, less accurate: see the module doc)
    "line_stereo": "match",
    "search_patch": 2,
    "search_uniqueness": 0.15,
    "search_refine_patch": 3,
    # left-right point matching: "method" = the method's own point matcher under
    # the epipolar gate, "mnn" = mutual nearest neighbour descriptor matching
    # under the sparse epipolar gate (cheap; what the ORB/SIFT methods use anyway)
    "point_matcher": "method",
    # Lowe ratio of the "mnn" stereo point matcher (best / second-best descriptor distance
    # among a keypoint's same-row candidates); 0.85 = MutualNN's default. For method2 the
    # GNN stays the default: XFeat + mnn left-right had 0.845 / 0.872 disparity precision
    # (within 1 px of GT, clear) at ratio 0.85 / 0.7 against the GNN's 0.901, and ATE
    # 0.123 / 0.102 m (clear) and 0.68 / 0.52 m (fog) against 0.050 / 0.229.
    "point_mnn_ratio": 0.85,
    # the method's matcher sees only the features that have at least one partner inside
    # the epipolar gate (a rectified pair: same rows, disparity in range); the others
    # cannot be matched left-right, they were only context for a learned matcher and cost
    # its attention O(N0 N1). Points: ~88 % have a partner; lines: ~55-60 % of the L-points
    # lie on a line with one (near-horizontal lines never do). Off by default: for method2
    # on the default drive (clear / fog / night / glare, mask gt) line pruning cut the
    # stereo-line GNN ~3x and triangulated 5-7 % more lines, but moved ATE from 0.050 /
    # 0.229 / 0.128 / 0.071 m to 0.060 / 0.210 / 0.122 / 0.078, point pruning to 0.058 /
    # 0.312 / 0.130 / 0.060 (the network sees other context, so other matches).
    "point_gate_prune": False,
    "line_gate_prune": False,
}
# Both ends of every number (registry.check_range).
CONF_RANGES: dict[str, tuple[float, float]] = {
    "row_tol": (0.0, 100.0),
    "d_min": (0.0, 10_000.0),
    "d_max": (0.1, 10_000.0),
    "patch": (1, 101),
    "line_samples": (2, 1000),
    "line_min_angle_deg": (0.0, 90.0),
    "line_max_depth": (0.1, 1e5),
    "max_depth": (0.1, 1e5),
    "line_min_inliers": (1, 1000),
    "line_row_overlap": (0.0, 1.0),
    "sgbm_num_disparities": (16, 1024),
    "sgbm_block": (1, 51),
    "search_patch": (0, 50),
    "search_uniqueness": (0.0, 1.0),
    "search_refine_patch": (0, 50),
    "point_mnn_ratio": (0.0, 1.0),
}


LINE_STEREO = ("match", "search")
STEREO_POINT_MATCHERS = ("method", "mnn")


@dataclass
class StereoPoints:
    P: np.ndarray  # (N, 3) left-camera coordinates, NaN where invalid
    valid: np.ndarray  # (N,) bool


@dataclass
class StereoLines:
    P: np.ndarray  # (L, 2, 3) 3D endpoints in the left camera frame, NaN where invalid
    valid: np.ndarray  # (L,) bool


def epipolar_pairs(xy0: np.ndarray, xy1: np.ndarray, row_tol: float, d_min: float, d_max: float):
    """Index pairs (i, j) with |y0 - y1| <= row_tol and d_min <= x0 - x1 <= d_max (rectified
    stereo gate), found through rows sorted by y instead of an (N0, N1) table."""
    o = np.argsort(xy1[:, 1], kind="stable")
    y1 = xy1[o, 1]
    lo = np.searchsorted(y1, xy0[:, 1] - row_tol, "left")
    hi = np.searchsorted(y1, xy0[:, 1] + row_tol, "right")
    cnt = hi - lo
    i = np.repeat(np.arange(len(xy0)), cnt)
    start = np.repeat(lo - np.concatenate([[0], np.cumsum(cnt)[:-1]]), cnt)
    j = o[start + np.arange(cnt.sum())]
    du = xy0[i, 0] - xy1[j, 0]
    keep = (du >= d_min) & (du <= d_max)
    return i[keep], j[keep]


def dense_gate(xy0: np.ndarray, xy1: np.ndarray, row_tol: float, d_min: float, d_max: float) -> np.ndarray:
    """(N0, N1) bool: ``|y0 - y1| <= row_tol`` and ``d_min <= x0 - x1 <= d_max``, the
    rectified stereo gate as a table for matchers that take one. Evaluated on the pairs
    :func:`epipolar_pairs` finds within a slightly wider gate (a superset, rounding aside)
    with the same float expressions as the full (N0, N1) arithmetic, so the table is the
    same (1024 x 1024 XFeat keypoints: ~0.5 ms instead of ~5)."""
    eps = 1e-2  # far above float32 rounding at image coordinates
    i, j = epipolar_pairs(xy0, xy1, row_tol + eps, d_min - eps, d_max + eps)
    dv = np.abs(xy0[i, 1] - xy1[j, 1])
    du = xy0[i, 0] - xy1[j, 0]
    keep = (dv <= row_tol) & (du >= d_min) & (du <= d_max)
    out = np.zeros((len(xy0), len(xy1)), bool)
    out[i[keep], j[keep]] = True
    return out


class SparseStereo:
    def __init__(self, rig: StereoRig, conf: dict):
        self.rig, self.c = rig, conf
        if conf["line_stereo"] not in LINE_STEREO:
            raise ValueError(f"stereo.line_stereo: expected one of {LINE_STEREO}, got {conf['line_stereo']!r}")
        if conf["point_matcher"] not in STEREO_POINT_MATCHERS:
            raise ValueError(
                f"stereo.point_matcher: expected one of {STEREO_POINT_MATCHERS}, got {conf['point_matcher']!r}"
            )
        self._mnn = MutualNN(ratio=conf["point_mnn_ratio"])

    @property
    def needs_right_lines(self) -> bool:
        """Whether :meth:`lines` uses line segments detected in the right image."""
        return self.c["line_stereo"] == "match"

    # ------------------------------------------------------------------ points
    def points(self, left: np.ndarray, right: np.ndarray, kl: Keypoints, kr: Keypoints, matcher) -> StereoPoints:
        n = len(kl)
        P = np.full((n, 3), np.nan)
        valid = np.zeros(n, bool)
        if n == 0 or len(kr) == 0:
            return StereoPoints(P, valid)
        c = self.c
        if c["point_matcher"] == "mnn":
            matcher = self._mnn
        if isinstance(matcher, MutualNN):
            # sparse epipolar gate: only pairs on the same rows are ever compared
            ii, jj = epipolar_pairs(kl.xy, kr.xy, c["row_tol"], c["d_min"], c["d_max"])
            mc = matcher.conf
            m = sparse_nn_match(kl.desc, kr.desc, ii, jj, kl.desc_kind, mc["ratio"], mc["mutual"], mc["max_distance"])
        else:  # other matchers get the dense gate
            allowed = dense_gate(kl.xy, kr.xy, c["row_tol"], c["d_min"], c["d_max"])
            if c["point_gate_prune"]:
                m = _gated_subsets(matcher, kl, kr, allowed, left, right)
            else:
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
    def lines(self, left: np.ndarray, right: np.ndarray, ll: Lines, lr: Lines | None, matcher) -> StereoLines:
        n = len(ll)
        out = StereoLines(np.full((n, 2, 3), np.nan), np.zeros(n, bool))
        if self.c["line_stereo"] == "search":
            return self._lines_search(left, right, ll, out)
        if n == 0 or lr is None or len(lr) == 0:
            return out
        c = self.c
        sl, sr = ll.segments.astype(np.float64), lr.segments.astype(np.float64)
        hr = segment_lines(sr)
        # row overlap of the vertical extents, relative to the left segment's extent
        lo_l, hi_l = np.minimum(sl[:, 1], sl[:, 3]), np.maximum(sl[:, 1], sl[:, 3])
        lo_r, hi_r = np.minimum(sr[:, 1], sr[:, 3]), np.maximum(sr[:, 1], sr[:, 3])
        ov = np.minimum(hi_l[:, None], hi_r[None]) - np.maximum(lo_l[:, None], lo_r[None])
        ov = ov / np.maximum(hi_l - lo_l, 1e-6)[:, None]
        mid = (sl[:, :2] + sl[:, 2:]) / 2
        with np.errstate(divide="ignore", invalid="ignore"):
            ur = -(hr[None, :, 1] * mid[:, None, 1] + hr[None, :, 2]) / hr[None, :, 0]
        dmid = mid[:, None, 0] - ur
        allowed = (ov >= c["line_row_overlap"]) & (dmid >= c["d_min"]) & (dmid <= c["d_max"])
        allowed &= _not_horizontal(ll, c["line_min_angle_deg"])[:, None]
        if c["line_gate_prune"]:
            m = _gated_subsets(matcher, ll, lr, allowed, left, right)
        else:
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

    def _lines_search(self, left, right, ll: Lines, out: StereoLines) -> StereoLines:
        """Stereo lines without detecting lines in the right image.

        Each left line is sampled at integer rows; per sample a coarse SAD row search at
        half resolution (:func:`search_disparities`) finds the right-image edge, then the
        disparity is refined to sub-pixel at full resolution (:func:`refine_disparity`,
        7x7 SAD + parabola). Measured on a rendered 640x480 frame against the GT 3D lines:
        per-sample median |error| 0.18 px (a gradient-peak refinement tried instead gave
        0.36 px and 3.5x the 3D error, so it was dropped). A 3D line projects to a line
        in both images and its disparity is affine along the segment, so wrong samples
        (repetitive texture) fall out of the robust 3D fit as outliers."""
        c = self.c
        good = np.where(_not_horizontal(ll, c["line_min_angle_deg"]))[0] if len(ll) else np.zeros(0, np.int64)
        if len(good) == 0:
            return out
        segs = ll.segments[good].astype(np.float64)
        pts = row_samples(segs, c["line_samples"])  # (K, S, 2), integer rows
        xy = pts.reshape(-1, 2)
        d0 = search_disparities(left, right, xy, c)
        d = refine_disparity(left, right, xy, d0, int(c["search_refine_patch"]), radius=2)
        d = d.reshape(pts.shape[:2])
        ok = np.isfinite(d) & (d >= c["d_min"]) & (d <= c["d_max"])
        P, valid = lift_lines(self.rig, segs, pts, np.where(ok, d, 1.0), ok, c)
        out.P[good[valid]], out.valid[good[valid]] = P[valid], True
        return out


def row_samples(segs: np.ndarray, n: int) -> np.ndarray:
    """(K, 4) non-horizontal segments -> (K, n, 2) points on them at integer rows, evenly
    spread between the end rows (x from the segment's line equation)."""
    y0, y1 = segs[:, 1], segs[:, 3]
    t = np.linspace(0.0, 1.0, n)[None]
    lo, hi = np.minimum(y0, y1), np.maximum(y0, y1)
    rows = np.rint(np.ceil(lo)[:, None] + t * (np.floor(hi) - np.ceil(lo))[:, None])
    dy = np.where(np.abs(y1 - y0) < 1e-9, 1e-9, y1 - y0)
    x = segs[:, None, 0] + (rows - y0[:, None]) / dy[:, None] * (segs[:, None, 2] - segs[:, None, 0])
    return np.stack([x, rows], axis=2)


def search_disparities(left: np.ndarray, right: np.ndarray, xy: np.ndarray, c: dict) -> np.ndarray:
    """Coarse disparity (N,) of left pixels ``xy`` (N, 2) by SAD row search in the rectified
    right image, good to +-1 px (refine it: :func:`refine_disparity`); NaN where the search
    fails (border, not unique). Runs at half resolution: 3 x (2 ``search_patch`` + 1) SAD
    patches over [d_min, d_max] / 2."""
    n = len(xy)
    out = np.full(n, np.nan)
    if n == 0:
        return out
    l1, r1 = cv2.pyrDown(left), cv2.pyrDown(right)
    h1, w1 = l1.shape
    p = int(c["search_patch"])
    # pixel-centre convention: full-res x -> half-res (x + 0.5) / 2 - 0.5
    u = np.rint((xy[:, 0] + 0.5) / 2 - 0.5).astype(np.int64)
    v = np.rint((xy[:, 1] + 0.5) / 2 - 0.5).astype(np.int64)
    dlo, dhi = int(np.floor(c["d_min"] / 2)), int(np.ceil(c["d_max"] / 2))
    inside = (u - p >= 0) & (u + p < w1) & (v - 1 >= 0) & (v + 1 < h1) & (u - dlo - p >= 0)
    idx = np.where(inside)[0]
    if len(idx) == 0:
        return out
    u, v = u[idx], v[idx]
    pad = dhi + p
    r1p = cv2.copyMakeBorder(r1, 0, 0, pad, 0, cv2.BORDER_REPLICATE)
    rows = v[:, None, None] + np.arange(-1, 2)[None, :, None]
    Lp = l1[rows, u[:, None, None] + np.arange(-p, p + 1)[None, None, :]].astype(np.int16)  # (M, 3, 2p+1)
    cols = (u - dhi - p + pad)[:, None] + np.arange(dhi - dlo + 2 * p + 1)[None]
    strip = r1p[rows, cols[:, None, :]].astype(np.int16)  # (M, 3, D + 2p); window j <-> d = dhi - j
    nd = dhi - dlo + 1
    # one (M, D) vector op per patch pixel: ~10x faster than reducing an (M, 3, D, 2p+1) block
    cost = np.zeros((len(idx), nd), np.int32)
    for r in range(3):
        for k in range(2 * p + 1):
            cost += np.abs(strip[:, r, k : k + nd] - Lp[:, r, k : k + 1])
    cost = cost.astype(np.float64)
    dk = dhi - np.arange(nd)
    cost[(u[:, None] - dk[None] - p) < 0] = np.inf  # right patch left of the image
    best = np.argmin(cost, axis=1)
    cb = cost[np.arange(len(idx)), best]
    # uniqueness (StereoBM-style): the best cost beats every candidate outside +-2 of it
    # by ``search_uniqueness``; periodic texture (stripes, window rows) fails this
    near = np.abs(np.arange(nd)[None] - best[:, None]) <= 2
    second = np.where(near, np.inf, cost).min(axis=1)
    unique = np.isfinite(cb) & (cb * (1.0 + c["search_uniqueness"]) < second)
    # half-res winner -> full-res disparity (+-1 px; callers refine)
    out[idx] = np.where(unique, 2.0 * dk[best], np.nan)
    return out


class SGBMStereo(SparseStereo):
    """Dense SGBM disparity, sampled at features. Kept for comparison (see module doc)."""

    def __init__(self, rig: StereoRig, conf: dict):
        super().__init__(rig, conf)
        nd = int(np.ceil(conf["sgbm_num_disparities"] / 16) * 16)
        b = int(conf["sgbm_block"])
        self._sgbm = cv2.StereoSGBM_create(
            minDisparity=0,
            numDisparities=nd,
            blockSize=b,
            P1=8 * b * b,
            P2=32 * b * b,
            uniquenessRatio=10,
            speckleWindowSize=50,
            speckleRange=2,
            mode=cv2.STEREO_SGBM_MODE_SGBM,
        )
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


def _gated_subsets(matcher, f0, f1, allowed: np.ndarray, left: np.ndarray, right: np.ndarray) -> Matches:
    """``matcher`` on the features of each side that have a partner in ``allowed`` (the
    rest could not be matched), indices mapped back to the full sets."""
    i0, i1 = np.flatnonzero(allowed.any(1)), np.flatnonzero(allowed.any(0))
    if len(i0) == 0:
        return Matches.empty()
    m = matcher(f0.subset(i0), f1.subset(i1), allowed=allowed[np.ix_(i0, i1)], image0=left, image1=right)
    if len(m) == 0:
        return Matches.empty()
    return Matches(np.stack([i0[m.idx[:, 0]], i1[m.idx[:, 1]]], 1).astype(np.int64), m.scores)


def _not_horizontal(lines: Lines, min_angle_deg: float) -> np.ndarray:
    # Near-horizontal lines are parallel to the baseline: their disparity is unobservable.
    a = lines.angles
    return np.minimum(a, np.pi - a) >= np.radians(min_angle_deg)


def lift_lines(
    rig: StereoRig, segs: np.ndarray, pts: np.ndarray, d: np.ndarray, ok: np.ndarray, c: dict
) -> tuple[np.ndarray, np.ndarray]:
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
    tol = np.maximum(0.02, 3.0 * z**2 / (K.fx * rig.baseline) * 0.5)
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


def refine_disparity(
    left: np.ndarray, right: np.ndarray, xy: np.ndarray, d: np.ndarray, patch: int, radius: int = 2
) -> np.ndarray:
    """Sub-pixel disparity: SAD of a (2p+1)^2 patch over integer shifts +-radius around the
    matched disparity, parabola through the best cost and its neighbours. NaN if the
    minimum lies on the search border (the descriptor match was off)."""
    h, w = left.shape
    p = patch
    u = np.rint(xy[:, 0]).astype(int)
    v = np.rint(xy[:, 1]).astype(int)
    fin = np.isfinite(d)
    d0 = np.rint(np.where(fin, d, 0.0)).astype(int)
    shifts = np.arange(-radius, radius + 1)
    ok = fin & (u - p >= 0) & (u + p < w) & (v - p >= 0) & (v + p < h)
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
    c = merge_config("stereo", DEFAULT_CONF, conf, ranges=CONF_RANGES)
    if c["method"] == "sparse":
        return SparseStereo(rig, c)
    if c["method"] == "sgbm":
        return SGBMStereo(rig, c)
    raise ValueError(f"stereo.method: expected 'sparse' or 'sgbm', got {c['method']!r}")
