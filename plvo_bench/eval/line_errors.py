"""What kind of mistake each wrong line match is (issue 13, item 3: "measure each on the
sort of wrong matches"), from the exact 3D line GT.

A line match is wrong when the two segments' GT line ids differ and at least one has an
id (:func:`plvo_bench.eval.matching.line_match_labels`). Each wrong match gets one kind:

``near_miss``
    One segment has no id, but under a relaxed rule (``NEAR_PX`` = 2x the 3 px endpoint
    distance, ``NEAR_DEG`` = 2x the 5 deg angle, ``NEAR_OVERLAP`` 25 % instead of 50 %) it
    would lie on the other segment's GT line: the matcher was right about the line, the
    detector's segment sits just outside the labelling rule.
``unlabelled``
    One segment has no id and is not a near miss: a line that is not in the GT (shadow
    edge, texture, detector noise) matched to a GT line, or a GT line to one.
``collinear``
    Both have ids; the 3D lines are parallel (<= ``PARALLEL_DEG``) and on the same
    supporting line (<= ``COLLINEAR_M`` apart): pieces of different objects that line up.
``parallel``
    Parallel 3D lines closer than ``CLOSE_M`` (0.3 m): the two edges of a ledge, a frame, a
    kerb; a few pixels apart in the image, under XFeat's 8-px descriptor cell.
``repetitive``
    Parallel 3D lines farther apart: floors, window rows, repeated facade elements.
``other``
    Not parallel: the descriptors or the vote went wrong for no geometric reason.

The 3D distance between two parallel lines is the distance of one segment's midpoint to
the other's infinite line, both in world coordinates of the frame's time (``endpoints3d``
of :class:`plvo_bench.gt.lines2d.Lines2D`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import matching as mt

KINDS = ("near_miss", "unlabelled", "collinear", "parallel", "repetitive", "other")
NEAR_PX = 2.0 * mt.LINE_PX
NEAR_DEG = 2.0 * mt.LINE_DEG
NEAR_OVERLAP = 0.25
PARALLEL_DEG = 5.0
COLLINEAR_M = 0.05
CLOSE_M = 0.3


@dataclass
class SegmentGT:
    """What the sort needs about one image's detected segments."""

    seg_idx: np.ndarray  # (S,) GT piece each segment lies on (assign_line_segments), -1 none
    near_ids: np.ndarray  # (S,) GT line id under the relaxed rule, -1 none
    endpoints3d: np.ndarray  # (G, 2, 3) world endpoints of the image's GT pieces


def segment_gt(segments: np.ndarray, gt_segments: np.ndarray, gt_ids: np.ndarray, endpoints3d: np.ndarray) -> SegmentGT:
    """The sort's view of detected ``segments`` against one image's GT pieces."""
    idx = mt.assign_line_segments(segments, gt_segments)
    near = mt.assign_line_segments(segments, gt_segments, px=NEAR_PX, max_deg=NEAR_DEG, min_overlap=NEAR_OVERLAP)
    return SegmentGT(idx, mt.segment_line_ids(near, gt_ids), np.asarray(endpoints3d, np.float64).reshape(-1, 2, 3))


def _parallel_distance(p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Angle (deg) between 3D segments p, q (K, 2, 3) and the distance (m) of q's midpoint to
    p's infinite line."""
    dp, dq = p[:, 1] - p[:, 0], q[:, 1] - q[:, 0]
    up = dp / np.maximum(np.linalg.norm(dp, axis=1, keepdims=True), 1e-12)
    uq = dq / np.maximum(np.linalg.norm(dq, axis=1, keepdims=True), 1e-12)
    ang = np.degrees(np.arccos(np.clip(np.abs(np.sum(up * uq, axis=1)), 0.0, 1.0)))
    r = q.mean(axis=1) - p[:, 0]
    perp = r - np.sum(r * up, axis=1, keepdims=True) * up
    return ang, np.linalg.norm(perp, axis=1)


def sort_wrong_matches(
    matches: np.ndarray, ids0: np.ndarray, ids1: np.ndarray, gt0: SegmentGT, gt1: SegmentGT
) -> dict[str, int]:
    """Count of each kind (:data:`KINDS`) among the wrong matches of one pair."""
    m = np.asarray(matches, np.int64).reshape(-1, 2)
    out = dict.fromkeys(KINDS, 0)
    if len(m) == 0:
        return out
    a, b = np.asarray(ids0, np.int64)[m[:, 0]], np.asarray(ids1, np.int64)[m[:, 1]]
    wrong = mt.line_match_labels(m, ids0, ids1) == 0
    one_side = wrong & ((a == mt.NO_ID) | (b == mt.NO_ID))
    near = one_side & (
        ((a == mt.NO_ID) & (gt0.near_ids[m[:, 0]] == b)) | ((b == mt.NO_ID) & (gt1.near_ids[m[:, 1]] == a))
    )
    out["near_miss"] = int(near.sum())
    out["unlabelled"] = int((one_side & ~near).sum())
    both = wrong & ~one_side
    if both.any():
        p = gt0.endpoints3d[gt0.seg_idx[m[both, 0]]]
        q = gt1.endpoints3d[gt1.seg_idx[m[both, 1]]]
        ang, dist = _parallel_distance(p, q)
        par = ang <= PARALLEL_DEG
        out["collinear"] = int((par & (dist <= COLLINEAR_M)).sum())
        out["parallel"] = int((par & (dist > COLLINEAR_M) & (dist <= CLOSE_M)).sum())
        out["repetitive"] = int((par & (dist > CLOSE_M)).sum())
        out["other"] = int((~par).sum())
    return out


def add_counts(total: dict[str, int], more: dict[str, int]) -> dict[str, int]:
    return {k: total.get(k, 0) + more.get(k, 0) for k in KINDS}
