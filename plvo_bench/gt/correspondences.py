"""Exact point and line correspondences between two rendered views.

Points are reprojected with the rendered z-depth and the true poses; lines are matched
by the ID of their 3D line (see :mod:`plvo_bench.gt.lines2d`). Reprojection assumes a
static scene: pass ``ignore_mask_a`` (e.g. ``Frame.dynamic_mask_left``) to exclude
pixels on moving objects, which are then *ignored*, never labelled unmatched.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..conventions import Intrinsics, invert, transform
from .lines2d import Lines2D

# Reprojection status codes.
VISIBLE, NO_DEPTH, OUT_OF_VIEW, OCCLUDED, IGNORED = 0, 1, 2, 3, 4
# Label values in MatchLabels.matches0 / matches1 (glue-factory convention).
UNMATCHED, IGNORE = -1, -2


def sample_depth(depth: np.ndarray, uv: np.ndarray, *, consistent_rel: float = 0.01) -> np.ndarray:
    """z-depth at sub-pixel positions (N, 2); 0 where invalid or outside.

    Bilinear where the four surrounding pixels are valid and agree within
    ``consistent_rel`` (same surface), nearest pixel otherwise: interpolating across
    a depth discontinuity would invent a point floating between two surfaces.
    """
    H, W = depth.shape
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    u, v = uv[:, 0], uv[:, 1]
    inside = (u >= -0.5) & (u <= W - 0.5) & (v >= -0.5) & (v <= H - 0.5) & np.isfinite(u) & np.isfinite(v)
    u = np.where(inside, u, 0.0)
    v = np.where(inside, v, 0.0)
    d = depth.astype(np.float64)
    near = d[
        np.clip(np.floor(v + 0.5).astype(np.int64), 0, H - 1), np.clip(np.floor(u + 0.5).astype(np.int64), 0, W - 1)
    ]
    u0 = np.clip(np.floor(u).astype(np.int64), 0, W - 1)
    v0 = np.clip(np.floor(v).astype(np.int64), 0, H - 1)
    u1, v1 = np.minimum(u0 + 1, W - 1), np.minimum(v0 + 1, H - 1)
    fu = np.clip(u - u0, 0.0, 1.0)
    fv = np.clip(v - v0, 0.0, 1.0)
    c = np.stack([d[v0, u0], d[v0, u1], d[v1, u0], d[v1, u1]], axis=1)
    w = np.stack([(1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv], axis=1)
    cmin, cmax = c.min(axis=1), c.max(axis=1)
    smooth = (cmin > 0) & (cmax - cmin <= consistent_rel * cmin)
    out = np.where(smooth, (c * w).sum(axis=1), near)
    return np.where(inside, out, 0.0)


@dataclass
class Reprojection:
    uv: np.ndarray  # (N, 2) position in view b (NaN where no depth in a, or ignored)
    z: np.ndarray  # (N,) z-depth in view b of the reprojected 3D point
    status: np.ndarray  # (N,) int8, VISIBLE / NO_DEPTH / OUT_OF_VIEW / OCCLUDED / IGNORED

    @property
    def valid(self) -> np.ndarray:
        return self.status == VISIBLE


def reproject_points(
    uv_a: np.ndarray,
    depth_a: np.ndarray,
    T_world_a: np.ndarray,
    intr: Intrinsics,
    depth_b: np.ndarray,
    T_world_b: np.ndarray,
    *,
    occlusion_rel: float = 0.1,
    intr_b: Intrinsics | None = None,
    ignore_mask_a: np.ndarray | None = None,
) -> Reprojection:
    """Reproject pixels of view a into view b with depth and pose, with a status per point.

    Occluded: the depth rendered in b at the reprojected position differs from the
    point's own z in b by more than ``occlusion_rel`` (relative), or b sees sky there.
    """
    intr_b = intr_b or intr
    uv_a = np.asarray(uv_a, dtype=np.float64).reshape(-1, 2)
    za = sample_depth(depth_a, uv_a)
    status = np.full(len(uv_a), VISIBLE, np.int8)
    status[za <= 0] = NO_DEPTH
    if ignore_mask_a is not None:
        H, W = ignore_mask_a.shape
        r = np.clip(np.floor(uv_a[:, 1] + 0.5).astype(np.int64), 0, H - 1)
        c = np.clip(np.floor(uv_a[:, 0] + 0.5).astype(np.int64), 0, W - 1)
        status[(status == VISIBLE) & ignore_mask_a[r, c]] = IGNORED
    p_world = transform(np.asarray(T_world_a, dtype=np.float64), intr.unproject(uv_a, za))
    p_b = transform(invert(np.asarray(T_world_b, dtype=np.float64)), p_world)
    uv_b, z_b = intr_b.project(p_b)
    has = status == VISIBLE
    uv_b[~has | (za <= 0)] = np.nan
    out = has & ((z_b <= 0) | ~intr_b.in_image(np.nan_to_num(uv_b, nan=-1e9)))
    status[out] = OUT_OF_VIEW
    chk = status == VISIBLE
    db = sample_depth(depth_b, np.where(chk[:, None], uv_b, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        occ = chk & ((db <= 0) | (np.abs(db - z_b) > occlusion_rel * z_b))
    status[occ] = OCCLUDED
    return Reprojection(uv_b, z_b, status)


def gt_point_matches(
    uv_a: np.ndarray,
    depth_a: np.ndarray,
    T_world_a: np.ndarray,
    intr: Intrinsics,
    depth_b: np.ndarray,
    T_world_b: np.ndarray,
    *,
    occlusion_rel: float = 0.1,
    ignore_mask_a: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Where pixels of view a land in view b: ``(uv_in_b (N, 2), valid (N,))``.

    ``valid`` is True when a has depth there, the point is in front of b, inside b's
    image and not occluded in b (relative depth error <= ``occlusion_rel``).
    """
    rp = reproject_points(
        uv_a, depth_a, T_world_a, intr, depth_b, T_world_b, occlusion_rel=occlusion_rel, ignore_mask_a=ignore_mask_a
    )
    return rp.uv, rp.valid


@dataclass
class MatchLabels:
    """Keypoint match labels (glue-factory / SuperGlue training convention).

    ``matches0[i]`` is the index of kpts_b matched to kpts_a[i], ``UNMATCHED`` (-1) when
    i belongs in the dustbin, ``IGNORE`` (-2) when its label is unknown; ``matches1``
    likewise for kpts_b.
    """

    matches0: np.ndarray  # (N,) int64
    matches1: np.ndarray  # (M,) int64
    proj_a_in_b: Reprojection
    proj_b_in_a: Reprojection

    @property
    def assignment(self) -> np.ndarray:
        """(N, M) bool, True for positive pairs."""
        A = np.zeros((len(self.matches0), len(self.matches1)), bool)
        i = np.flatnonzero(self.matches0 >= 0)
        A[i, self.matches0[i]] = True
        return A

    @property
    def pairs(self) -> np.ndarray:
        """(K, 2) index pairs (i in a, j in b) of the positives."""
        i = np.flatnonzero(self.matches0 >= 0)
        return np.stack([i, self.matches0[i]], axis=1)


def keypoint_match_labels(
    kpts_a: np.ndarray,
    kpts_b: np.ndarray,
    depth_a: np.ndarray,
    T_world_a: np.ndarray,
    depth_b: np.ndarray,
    T_world_b: np.ndarray,
    intr: Intrinsics,
    *,
    pos_px: float = 3.0,
    neg_px: float = 5.0,
    occlusion_rel: float = 0.1,
    ignore_mask_a: np.ndarray | None = None,
    ignore_mask_b: np.ndarray | None = None,
) -> MatchLabels:
    """Labels from depth and pose (PROTOCOLS.md, glue-factory style).

    With d_ab[i, j] the distance of a_i reprojected into b to b_j and d_ba[i, j] the
    distance of b_j reprojected into a to a_i, and d = max(d_ab, d_ba) over pairs where
    both reprojections are visible:

    - positive: i and j are mutual nearest neighbours under d and d < ``pos_px``;
    - unmatched: the point has valid depth and is out of view or occluded in the other
      image, or its one-way minimum distance (d_ab for a, d_ba for b) exceeds ``neg_px``;
    - ignored: everything else (no depth, dynamic, or ambiguous between the thresholds).
    """
    kpts_a = np.asarray(kpts_a, dtype=np.float64).reshape(-1, 2)
    kpts_b = np.asarray(kpts_b, dtype=np.float64).reshape(-1, 2)
    ra = reproject_points(
        kpts_a, depth_a, T_world_a, intr, depth_b, T_world_b, occlusion_rel=occlusion_rel, ignore_mask_a=ignore_mask_a
    )
    rb = reproject_points(
        kpts_b, depth_b, T_world_b, intr, depth_a, T_world_a, occlusion_rel=occlusion_rel, ignore_mask_a=ignore_mask_b
    )
    N, M = len(kpts_a), len(kpts_b)
    m0 = np.full(N, IGNORE, np.int64)
    m1 = np.full(M, IGNORE, np.int64)
    # Valid depth but not seen in the other view: certainly unmatched.
    m0[(ra.status == OUT_OF_VIEW) | (ra.status == OCCLUDED)] = UNMATCHED
    m1[(rb.status == OUT_OF_VIEW) | (rb.status == OCCLUDED)] = UNMATCHED
    if N == 0 or M == 0:
        m0[ra.valid] = UNMATCHED
        m1[rb.valid] = UNMATCHED
        return MatchLabels(m0, m1, ra, rb)

    # KD-trees instead of dense N x M distance matrices (2k x 2k keypoints: 1 s -> ms).
    va, vb = np.flatnonzero(ra.valid), np.flatnonzero(rb.valid)
    tree_a, tree_b = cKDTree(kpts_a), cKDTree(kpts_b)
    if len(va):
        m0[va[tree_b.query(ra.uv[va])[0] > neg_px]] = UNMATCHED
    if len(vb):
        m1[vb[tree_a.query(rb.uv[vb])[0] > neg_px]] = UNMATCHED
    if len(va) == 0 or len(vb) == 0:
        return MatchLabels(m0, m1, ra, rb)
    # A pair with d = max(d_ab, d_ba) < pos_px has d_ab < pos_px: only those can be the
    # mutual nearest neighbours that become positives, so the sparse search is exact.
    sp = cKDTree(ra.uv[va]).sparse_distance_matrix(tree_b, pos_px, output_type="ndarray")
    i, j = va[sp["i"]], sp["j"]
    both = rb.valid[j]
    i, j = i[both], j[both]
    d = np.maximum(sp["v"][both], np.linalg.norm(kpts_a[i] - rb.uv[j], axis=1))
    keep = d < pos_px
    i, j, d = i[keep], j[keep], d[keep]
    best_j = _argmin_by_group(i, j, d)
    best_i = _argmin_by_group(j, i, d)
    pos = np.array([best_i.get(jj) == ii for ii, jj in best_j.items()], bool)
    ii = np.fromiter(best_j.keys(), np.int64, len(best_j))[pos]
    jj = np.fromiter(best_j.values(), np.int64, len(best_j))[pos]
    m0[ii] = jj
    m1[jj] = ii
    return MatchLabels(m0, m1, ra, rb)


def _argmin_by_group(g: np.ndarray, other: np.ndarray, d: np.ndarray) -> dict[int, int]:
    """For each group value, the ``other`` with the smallest d (ties: smallest index)."""
    order = np.lexsort((other, d, g))
    g, other = g[order], other[order]
    first = np.ones(len(g), bool)
    first[1:] = g[1:] != g[:-1]
    return dict(zip(g[first].tolist(), other[first].tolist()))


def gt_line_matches(
    lines_a: Lines2D, lines_b: Lines2D, *, min_overlap: float = 0.0, one_to_one: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pieces of the same 3D line seen in both views: ``(idx_a, idx_b, overlap)``.

    A pair is returned when both pieces carry the same ``line_id`` and their parameter
    ranges on that line intersect; ``overlap`` is the intersection length divided by
    the shorter of the two ranges (1 = one piece covers the other), and pairs with
    ``overlap <= min_overlap`` are dropped. With ``one_to_one`` each piece keeps at most
    its best partner (greedy by overlap), as a matcher's one-to-one output would.

    Silhouette pieces (``Lines2D.silhouette``, :mod:`plvo_bench.gt.silhouettes`) never pair:
    their id names a different 3D line in every view. Indices refer to the full inputs.
    """
    fa, fb = np.flatnonzero(~lines_a.silhouette), np.flatnonzero(~lines_b.silhouette)
    ia, ib, overlap = _same_line_pairs(lines_a.subset(fa), lines_b.subset(fb), min_overlap, one_to_one)
    return fa[ia], fb[ib], overlap


def _same_line_pairs(
    lines_a: Lines2D, lines_b: Lines2D, min_overlap: float, one_to_one: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`gt_line_matches` over pieces of fixed 3D lines only."""
    empty = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
    if len(lines_a) == 0 or len(lines_b) == 0:
        return empty
    order_b = np.argsort(lines_b.line_id, kind="stable")
    ids_b = lines_b.line_id[order_b]
    lo = np.searchsorted(ids_b, lines_a.line_id, side="left")
    hi = np.searchsorted(ids_b, lines_a.line_id, side="right")
    cnt = hi - lo
    ia = np.repeat(np.arange(len(lines_a)), cnt)
    if len(ia) == 0:
        return empty
    first = np.cumsum(cnt) - cnt
    ib = order_b[lo[ia] + (np.arange(len(ia)) - first[ia])]
    ra = np.sort(lines_a.t_range[ia], axis=1)
    rb = np.sort(lines_b.t_range[ib], axis=1)
    inter = np.minimum(ra[:, 1], rb[:, 1]) - np.maximum(ra[:, 0], rb[:, 0])
    shorter = np.maximum(np.minimum(ra[:, 1] - ra[:, 0], rb[:, 1] - rb[:, 0]), 1e-12)
    overlap = np.clip(inter / shorter, 0.0, None)
    ok = (inter > 0) & (overlap > min_overlap)
    ia, ib, overlap = ia[ok], ib[ok], overlap[ok]
    if one_to_one and len(ia):
        order = np.argsort(-overlap, kind="stable")
        used_a, used_b, keep = set(), set(), []
        for k in order:  # few candidates per line: a Python loop is cheap here
            if ia[k] not in used_a and ib[k] not in used_b:
                used_a.add(ia[k])
                used_b.add(ib[k])
                keep.append(k)
        keep = np.sort(np.asarray(keep, np.int64))
        ia, ib, overlap = ia[keep], ib[keep], overlap[keep]
    return ia.astype(np.int64), ib.astype(np.int64), overlap
