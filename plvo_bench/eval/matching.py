"""Match counts (the paper's Table II: D, M, M/D %) and precision / recall against exact GT.

Points (temporal match ``(i, j)``: prev keypoint i <-> cur keypoint j)
    ``proj[i]`` is the GT reprojection of prev keypoint i into the current image (GT depth +
    GT poses, occlusion-checked; see ``plvo_bench.gt.correspondences.gt_point_matches``).
    Keypoints whose reprojection is not ``valid`` (no depth, out of view, occluded, on a
    moving object) are *ignored*: a match starting there counts neither as correct nor as wrong.

    * correct: ``||proj[i] - kpts_cur[j]|| <= POINT_PX`` (3 px);
    * precision = correct / evaluable matches;
    * GT pairs: (i, j) mutual nearest neighbours between valid ``proj`` and ``kpts_cur`` with
      distance <= 3 px (the SuperGlue / glue-factory rule, one direction of reprojection);
    * recall = predicted matches that are GT pairs / GT pairs.

Lines
    Each detected segment gets the id of the GT 2D line segment it lies on
    (:func:`assign_line_ids`): both endpoints within ``LINE_PX`` (3 px) of the GT segment's
    infinite line, direction within ``LINE_DEG`` (5 deg), and at least ``LINE_OVERLAP``
    (50 %) of the detected segment's length projecting inside the GT segment. Otherwise the
    segment has no id (-1). A segment on a pole *silhouette* (a per-frame GT class, see
    :mod:`plvo_bench.gt.silhouettes`) has no id either: the silhouette is a different 3D
    line in every frame and camera, so it cannot make a match correct (matched to a
    labelled line it is wrong, to another silhouette or an unlabelled segment ignored) and it
    is in no recall denominator or line triangulation error. It still counts as a detected
    line in the line-detection metrics (:mod:`plvo_bench.eval.line_detection`).

    * a match is evaluable when at least one of its two segments has an id (a labelled line
      matched to an unlabelled one is wrong; two unlabelled segments, e.g. shadow edges, are
      ignored);
    * correct: both ids equal and >= 0;
    * recall denominator: prev segments with an id that also appears among the current
      segments; numerator: those whose predicted match carries the same id.
    * recall over visible lines (``recall_visible``, when the sequence stores per-condition
      line contrast, see :mod:`plvo_bench.gt.visibility`): the same, restricted to GT
      pairs seen in both images: a prev segment counts when the GT segment it lies on
      (:func:`assign_line_segments`) is visible in the prev image and its id appears
      among current segments whose GT segment is visible in the current image. None
      without contrast data.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..gt.correspondences import gt_point_matches

POINT_PX = 3.0
LINE_PX = 3.0
LINE_DEG = 5.0
LINE_OVERLAP = 0.5
NO_ID = -1


def _ratio(num: int, den: int) -> float | None:
    return float(num) / float(den) if den > 0 else None


@dataclass
class MatchStats:
    """Counts of one frame pair (or summed over frames). Ratios are None when undefined."""

    detections: int = 0  # D: features detected in the current frame
    matches: int = 0  # M: temporal matches handed to the pose solver
    evaluable: int = 0  # matches GT can judge
    correct: int = 0
    gt_pairs: int = 0  # recall denominator
    recalled: int = 0  # recall numerator
    # recall over GT lines visible in both images; None where visibility is unknown
    gt_pairs_visible: int | None = None
    recalled_visible: int | None = None

    @property
    def match_ratio_pct(self) -> float | None:
        r = _ratio(self.matches, self.detections)
        return None if r is None else 100.0 * r

    @property
    def precision(self) -> float | None:
        return _ratio(self.correct, self.evaluable)

    @property
    def recall(self) -> float | None:
        return _ratio(self.recalled, self.gt_pairs)

    @property
    def recall_visible(self) -> float | None:
        if self.gt_pairs_visible is None:
            return None
        return _ratio(self.recalled_visible or 0, self.gt_pairs_visible)

    def __add__(self, o: "MatchStats") -> "MatchStats":
        counts = (getattr(self, k) + getattr(o, k) for k in _COUNT_KEYS)
        return MatchStats(*counts, *(_add_known(getattr(self, k), getattr(o, k)) for k in _VISIBLE_KEYS))

    def to_dict(self) -> dict:
        d: dict[str, Any] = {k: int(getattr(self, k)) for k in _COUNT_KEYS}
        d.update(match_ratio_pct=self.match_ratio_pct, precision=self.precision, recall=self.recall)
        d.update({k: getattr(self, k) for k in _VISIBLE_KEYS}, recall_visible=self.recall_visible)
        return d


_COUNT_KEYS = ("detections", "matches", "evaluable", "correct", "gt_pairs", "recalled")
_VISIBLE_KEYS = ("gt_pairs_visible", "recalled_visible")


def _add_known(a: int | None, b: int | None) -> int | None:
    """Sum of counts where known: a frame pair without visibility data adds nothing."""
    return None if a is None and b is None else int(a or 0) + int(b or 0)


def total(stats: list[MatchStats]) -> MatchStats:
    out = MatchStats()
    for s in stats:
        out = out + s
    return out


def _check_matches(matches: np.ndarray, n_prev: int, n_cur: int, what: str) -> np.ndarray:
    m = np.asarray(matches, dtype=np.int64).reshape(-1, 2)
    if len(m) and (m.min() < 0 or m[:, 0].max() >= n_prev or m[:, 1].max() >= n_cur):
        raise ValueError(f"{what} matches index outside (prev {n_prev}, cur {n_cur}) features")
    return m


# ----------------------------------------------------------------------------- points


def gt_point_pairs(proj: np.ndarray, valid: np.ndarray, kpts_cur: np.ndarray, px: float = POINT_PX) -> np.ndarray:
    """(P, 2) GT pairs (i, j): mutual nearest neighbours of valid ``proj`` and ``kpts_cur``
    within ``px`` pixels."""
    proj = np.asarray(proj, dtype=np.float64).reshape(-1, 2)
    cur = np.asarray(kpts_cur, dtype=np.float64).reshape(-1, 2)
    vi = np.flatnonzero(np.asarray(valid, bool))
    if len(vi) == 0 or len(cur) == 0:
        return np.zeros((0, 2), np.int64)
    d = np.linalg.norm(proj[vi, None, :] - cur[None, :, :], axis=-1)  # (V, C)
    nn_ij = d.argmin(1)
    nn_ji = d.argmin(0)
    mutual = nn_ji[nn_ij] == np.arange(len(vi))
    close = d[np.arange(len(vi)), nn_ij] <= px
    keep = mutual & close
    return np.stack([vi[keep], nn_ij[keep]], axis=1).astype(np.int64)


def point_match_labels(
    kpts_cur: np.ndarray, matches: np.ndarray, proj: np.ndarray, valid: np.ndarray, px: float = POINT_PX
) -> np.ndarray:
    """Per match: 1 correct, 0 wrong, -1 ignored (prev keypoint without a valid GT reprojection)."""
    m = np.asarray(matches, np.int64).reshape(-1, 2)
    proj = np.asarray(proj, np.float64).reshape(-1, 2)
    valid = np.asarray(valid, bool).reshape(-1) & np.all(np.isfinite(proj), axis=1)
    if len(m) == 0:
        return np.zeros(0, np.int8)
    err = np.linalg.norm(proj[m[:, 0]] - np.asarray(kpts_cur, np.float64).reshape(-1, 2)[m[:, 1]], axis=1)
    ev = valid[m[:, 0]]
    return np.where(ev, (err <= px).astype(np.int8), np.int8(-1)).astype(np.int8)


def point_match_stats(
    kpts_prev: np.ndarray,
    kpts_cur: np.ndarray,
    matches: np.ndarray,
    proj: np.ndarray | None = None,
    valid: np.ndarray | None = None,
    px: float = POINT_PX,
) -> MatchStats:
    """Stats of one frame pair. Without ``proj`` only D and M are filled (no GT)."""
    n_prev, n_cur = len(kpts_prev), len(kpts_cur)
    m = _check_matches(matches, n_prev, n_cur, "point")
    s = MatchStats(detections=n_cur, matches=len(m))
    if proj is None:
        return s
    proj = np.asarray(proj, dtype=np.float64).reshape(-1, 2)
    valid = np.asarray(valid, bool).reshape(-1) & np.all(np.isfinite(proj), axis=1)
    if len(proj) != n_prev:
        raise ValueError(f"proj has {len(proj)} rows, expected one per prev keypoint ({n_prev})")
    lab = point_match_labels(kpts_cur, m, proj, valid, px)
    s.evaluable = int((lab >= 0).sum())
    s.correct = int((lab == 1).sum())
    gt = gt_point_pairs(proj, valid, kpts_cur, px)
    s.gt_pairs = len(gt)
    if len(gt) and len(m):
        gt_of = np.full(n_prev, -1, np.int64)
        gt_of[gt[:, 0]] = gt[:, 1]
        s.recalled = int(np.sum(gt_of[m[:, 0]] == m[:, 1]))
    return s


def point_match_hits(
    matches: np.ndarray, proj: np.ndarray, valid: np.ndarray, kpts_cur: np.ndarray, px: float = POINT_PX
) -> tuple[np.ndarray, int]:
    """(hit per match, GT pairs): a match is a hit when it is a GT pair of :func:`gt_point_pairs`
    (what :func:`point_match_stats` counts as recalled), for the PR curve."""
    m = np.asarray(matches, np.int64).reshape(-1, 2)
    proj = np.asarray(proj, np.float64).reshape(-1, 2)
    valid = np.asarray(valid, bool).reshape(-1) & np.all(np.isfinite(proj), axis=1)
    gt = gt_point_pairs(proj, valid, kpts_cur, px)
    gt_of = np.full(len(proj), -1, np.int64)
    gt_of[gt[:, 0]] = gt[:, 1]
    hit = gt_of[m[:, 0]] == m[:, 1] if len(m) else np.zeros(0, bool)
    return hit, len(gt)


def reproject_points(
    uv_prev,
    depth_prev,
    T_world_prev,
    intr,
    depth_cur,
    T_world_cur,
    occlusion_rel: float = 0.1,
    ignore_mask_prev: np.ndarray | None = None,
):
    """GT reprojection of prev keypoints into the current image (delegates to ``plvo_bench.gt``).

    ``ignore_mask_prev`` (H, W) bool marks moving objects: their keypoints are ignored,
    since a static-scene reprojection says nothing about them."""
    return gt_point_matches(
        np.asarray(uv_prev, np.float64),
        depth_prev,
        T_world_prev,
        intr,
        depth_cur,
        T_world_cur,
        occlusion_rel=occlusion_rel,
        ignore_mask_a=ignore_mask_prev,
    )


# ----------------------------------------------------------------------------- lines


def assign_line_ids(
    det: np.ndarray,
    gt_segments: np.ndarray,
    gt_ids: np.ndarray,
    px: float = LINE_PX,
    max_deg: float = LINE_DEG,
    min_overlap: float = LINE_OVERLAP,
) -> np.ndarray:
    """GT line id per detected segment (S,), ``NO_ID`` where none fits (see module doc).

    Among the GT segments that pass, the one with the largest overlap wins (ties: smaller
    mean endpoint distance)."""
    return segment_line_ids(assign_line_segments(det, gt_segments, px, max_deg, min_overlap), gt_ids)


def segment_line_ids(seg_idx: np.ndarray, gt_ids: np.ndarray) -> np.ndarray:
    """Line id of the GT segment ``seg_idx`` (from :func:`assign_line_segments`), ``NO_ID``
    for -1 and for silhouette segments (negative GT ids: no fixed 3D line, module doc)."""
    idx = np.asarray(seg_idx, np.int64).reshape(-1)
    gid = np.asarray(gt_ids, dtype=np.int64).reshape(-1)
    out = np.full(len(idx), NO_ID, np.int64)
    out[idx >= 0] = gid[idx[idx >= 0]]
    out[out < 0] = NO_ID
    return out


def assign_line_segments(
    det: np.ndarray,
    gt_segments: np.ndarray,
    px: float = LINE_PX,
    max_deg: float = LINE_DEG,
    min_overlap: float = LINE_OVERLAP,
) -> np.ndarray:
    """Index of the GT segment each detected segment lies on (S,), -1 where none fits
    (the rule of :func:`assign_line_ids`, which returns that segment's line id)."""
    det = np.asarray(det, dtype=np.float64).reshape(-1, 4)
    gts = np.asarray(gt_segments, dtype=np.float64).reshape(-1, 4)
    out = np.full(len(det), -1, np.int64)
    if len(det) == 0 or len(gts) == 0:
        return out
    a, b = gts[:, :2], gts[:, 2:]
    g_dir = b - a
    g_len = np.linalg.norm(g_dir, axis=1)
    ok_g = g_len > 1e-9
    g_unit = g_dir / np.maximum(g_len, 1e-9)[:, None]
    g_norm = np.stack([-g_unit[:, 1], g_unit[:, 0]], axis=1)
    p, q = det[:, :2], det[:, 2:]
    d_vec = q - p
    d_len = np.linalg.norm(d_vec, axis=1)
    d_unit = d_vec / np.maximum(d_len, 1e-9)[:, None]
    # (S, G) perpendicular distances of both endpoints to each GT infinite line
    dp = np.abs(np.einsum("sgk,gk->sg", p[:, None, :] - a[None], g_norm))
    dq = np.abs(np.einsum("sgk,gk->sg", q[:, None, :] - a[None], g_norm))
    cosang = np.abs(d_unit @ g_unit.T)
    ang_ok = cosang >= np.cos(np.radians(max_deg))
    # overlap: detected segment's extent along the GT line, clipped to [0, g_len]
    tp = np.einsum("sgk,gk->sg", p[:, None, :] - a[None], g_unit)
    tq = np.einsum("sgk,gk->sg", q[:, None, :] - a[None], g_unit)
    lo, hi = np.minimum(tp, tq), np.maximum(tp, tq)
    inter = np.clip(np.minimum(hi, g_len[None]) - np.maximum(lo, 0.0), 0.0, None)
    overlap = inter / np.maximum(d_len, 1e-9)[:, None]
    ok = (dp <= px) & (dq <= px) & ang_ok & (overlap >= min_overlap) & ok_g[None] & (d_len[:, None] > 1e-9)
    score = np.where(ok, overlap - 1e-3 * (dp + dq) / 2.0, -np.inf)
    best = score.argmax(1)
    has = np.isfinite(score[np.arange(len(det)), best])
    out[has] = best[has]
    return out


def line_match_labels(matches: np.ndarray, ids_prev: np.ndarray, ids_cur: np.ndarray) -> np.ndarray:
    """Per match: 1 correct, 0 wrong, -1 ignored (neither segment has a GT id)."""
    m = np.asarray(matches, np.int64).reshape(-1, 2)
    if len(m) == 0:
        return np.zeros(0, np.int8)
    a, b = np.asarray(ids_prev, np.int64)[m[:, 0]], np.asarray(ids_cur, np.int64)[m[:, 1]]
    lab = ((a == b) & (a != NO_ID)).astype(np.int8)
    lab[(a == NO_ID) & (b == NO_ID)] = -1
    return lab


def detection_visibility(seg_idx: np.ndarray, gt_visible: np.ndarray) -> np.ndarray:
    """Per detected segment: True when the GT segment it lies on (``seg_idx`` from
    :func:`assign_line_segments`, -1 = none) is visible (``gt_visible`` per GT segment)."""
    idx = np.asarray(seg_idx, np.int64).reshape(-1)
    vis = np.asarray(gt_visible, bool).reshape(-1)
    out = np.zeros(len(idx), bool)
    out[idx >= 0] = vis[idx[idx >= 0]]
    return out


def line_match_stats(
    n_prev: int,
    n_cur: int,
    matches: np.ndarray,
    ids_prev: np.ndarray | None = None,
    ids_cur: np.ndarray | None = None,
    visible_prev: np.ndarray | None = None,
    visible_cur: np.ndarray | None = None,
) -> MatchStats:
    """Stats of one frame pair of line matches; without ids only D and M are filled.

    ``visible_prev`` / ``visible_cur`` (per detected segment, see
    :func:`detection_visibility`) add the recall over visible GT lines."""
    m = _check_matches(matches, n_prev, n_cur, "line")
    s = MatchStats(detections=int(n_cur), matches=len(m))
    if ids_prev is None or ids_cur is None:
        return s
    ip = np.asarray(ids_prev, np.int64).reshape(-1)
    ic = np.asarray(ids_cur, np.int64).reshape(-1)
    if len(ip) != n_prev or len(ic) != n_cur:
        raise ValueError(f"line ids: got {len(ip)}/{len(ic)}, expected {n_prev}/{n_cur}")
    lab = line_match_labels(m, ip, ic)
    s.evaluable = int((lab >= 0).sum())
    s.correct = int((lab == 1).sum())
    cur_ids = set(ic[ic != NO_ID].tolist())
    recallable = np.array([i != NO_ID and i in cur_ids for i in ip.tolist()], bool)
    s.gt_pairs = int(recallable.sum())
    if len(m):
        hit = recallable[m[:, 0]] & (ip[m[:, 0]] == ic[m[:, 1]])
        s.recalled = int(len(np.unique(m[hit, 0])))
    if visible_prev is not None and visible_cur is not None:
        _visible_recall(s, m, ip, ic, visible_prev, visible_cur)
    return s


def line_match_hits(
    matches: np.ndarray,
    scores: np.ndarray,
    ids_prev: np.ndarray,
    ids_cur: np.ndarray,
    visible_prev: np.ndarray | None = None,
    visible_cur: np.ndarray | None = None,
) -> tuple[np.ndarray, int]:
    """(hit per match, GT lines) for the PR curve: the recall rule of :func:`line_match_stats`
    over the GT lines visible in both images when both visibilities are given (the
    ``recall_visible`` counts), else over all GT lines seen in both. A prev segment matched
    twice counts once, at its best-scored hit (the recall counts prev segments)."""
    m = np.asarray(matches, np.int64).reshape(-1, 2)
    ip = np.asarray(ids_prev, np.int64).reshape(-1)
    ic = np.asarray(ids_cur, np.int64).reshape(-1)
    if visible_prev is not None and visible_cur is not None:
        vp, vc = np.asarray(visible_prev, bool).reshape(-1), np.asarray(visible_cur, bool).reshape(-1)
        recallable = vp & (ip != NO_ID) & np.isin(ip, np.unique(ic[(ic != NO_ID) & vc]))
    else:
        recallable = (ip != NO_ID) & np.isin(ip, np.unique(ic[ic != NO_ID]))
    hit = np.zeros(len(m), bool)
    if len(m):
        c = np.flatnonzero(recallable[m[:, 0]] & (ip[m[:, 0]] == ic[m[:, 1]]))
        order = c[np.lexsort((-np.asarray(scores, np.float64).reshape(-1)[c], m[c, 0]))]
        first = np.r_[True, m[order[1:], 0] != m[order[:-1], 0]] if len(order) else np.zeros(0, bool)
        hit[order[first]] = True  # the best-scored hit of each prev segment
    return hit, int(recallable.sum())


def _visible_recall(
    s: MatchStats, m: np.ndarray, ip: np.ndarray, ic: np.ndarray, visible_prev: np.ndarray, visible_cur: np.ndarray
) -> None:
    """Fill the visible-line recall counts of ``s`` (rule in the module docstring)."""
    vp = np.asarray(visible_prev, bool).reshape(-1)
    vc = np.asarray(visible_cur, bool).reshape(-1)
    if len(vp) != len(ip) or len(vc) != len(ic):
        raise ValueError(f"line visibility: got {len(vp)}/{len(vc)}, expected {len(ip)}/{len(ic)}")
    seen_cur = np.unique(ic[(ic != NO_ID) & vc])
    recallable = vp & (ip != NO_ID) & np.isin(ip, seen_cur)
    s.gt_pairs_visible = int(recallable.sum())
    s.recalled_visible = 0
    if len(m):
        hit = recallable[m[:, 0]] & (ip[m[:, 0]] == ic[m[:, 1]])
        s.recalled_visible = int(len(np.unique(m[hit, 0])))


# ----------------------------------------------------------------------------- stereo lines


def point_line_distance(points: np.ndarray, line_a: np.ndarray, line_b: np.ndarray) -> np.ndarray:
    """Distance of 3D points (..., 3) to the infinite 3D lines through line_a, line_b (..., 3)."""
    p = np.asarray(points, np.float64)
    a = np.asarray(line_a, np.float64)
    d = np.asarray(line_b, np.float64) - a
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    if np.any(n < 1e-12):
        raise ValueError("degenerate GT 3D line (two identical points)")
    return np.linalg.norm(np.cross(p - a, d / n), axis=-1)


def stereo_line_metrics(n_left_lines: int, tri_endpoints: np.ndarray, gt_lines: np.ndarray) -> dict:
    """Stereo line metrics of one frame.

    ``tri_endpoints`` (K, 2, 3): endpoints of the K left lines that got a stereo match and a
    triangulated 3D line (world or camera frame, the same as ``gt_lines``);
    ``gt_lines`` (K, 2, 3): two points of the GT 3D line of each of those K lines.
    Returns the stereo match ratio K / n_left_lines and endpoint-to-GT-line distances (m).
    """
    tri = np.asarray(tri_endpoints, np.float64).reshape(-1, 2, 3)
    gt = np.asarray(gt_lines, np.float64).reshape(-1, 2, 3)
    if len(tri) != len(gt):
        raise ValueError(f"{len(tri)} triangulated lines but {len(gt)} GT lines")
    if len(tri) > n_left_lines:
        raise ValueError(f"{len(tri)} stereo lines exceed {n_left_lines} left lines")
    out: dict = {"n_left": int(n_left_lines), "n_stereo": int(len(tri)), "stereo_ratio": _ratio(len(tri), n_left_lines)}
    if len(tri) == 0:
        return {**out, "err_mean_m": None, "err_median_m": None, "err_rmse_m": None}
    e = point_line_distance(tri, gt[:, None, 0, :], gt[:, None, 1, :]).reshape(-1)
    return {
        **out,
        "err_mean_m": float(e.mean()),
        "err_median_m": float(np.median(e)),
        "err_rmse_m": float(np.sqrt(np.mean(e**2))),
    }
