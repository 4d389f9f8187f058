"""Per-frame evaluation of a VO run: one FrameRecord against the sequence's exact GT.

A record holds the matches of frame ``index`` against its reference frame
(:func:`ref_index`); its GT comes from the two frames the sequence returns for them
(GT depth, poses, 2D lines, line contrast, dynamic mask). Frames are duck-typed: any object
with the attributes the dataset reader's frames have; a missing attribute means that GT
is absent (counts only), never an error. No I/O here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..conventions import invert
from ..gt.visibility import is_visible
from ..vo.types import FrameRecord
from . import matching as mt


def ref_index(rec: FrameRecord) -> int:
    """Frame the record's *_prev arrays belong to: the VO's reference (previous frame or
    keyframe), index - 1 when the record does not say."""
    return rec.index - 1 if rec.ref_index is None else int(rec.ref_index)


@dataclass
class FrameGT:
    """GT of one record's frame pair; None where the sequence has no such GT."""

    proj: np.ndarray | None = None  # (N, 2) GT reprojection of the prev keypoints into cur
    valid: np.ndarray | None = None  # (N,) proj can judge a match (depth, in view, static)
    ids_prev: np.ndarray | None = None  # GT line id per prev segment (-1: none)
    ids_cur: np.ndarray | None = None
    visible_prev: np.ndarray | None = None  # the GT segment of each prev segment is visible
    visible_cur: np.ndarray | None = None


def _line_gt(segments: np.ndarray, frame: Any) -> tuple[np.ndarray, np.ndarray | None]:
    """GT line id per detected segment of a frame's left image, and whether the GT segment
    it lies on is visible in this condition (None: the sequence stores no line contrast)."""
    gt = frame.lines_left
    idx = mt.assign_line_segments(segments, gt.segments)
    ids = mt.segment_line_ids(idx, gt.line_id)
    contrast = getattr(frame, "contrast_left", None)
    if contrast is None:
        return ids, None
    return ids, mt.detection_visibility(idx, is_visible(contrast))


def frame_gt(rec: FrameRecord, prev_frame: Any, cur_frame: Any, intr: Any) -> FrameGT:
    """GT of one record; empty when a frame is missing (no GT for this pair), without the
    line parts when a frame has no 2D line GT."""
    if prev_frame is None or cur_frame is None or rec.index == 0:
        return FrameGT()
    if len(rec.kpts_prev):
        proj, valid = mt.reproject_points(
            rec.kpts_prev,
            prev_frame.depth_left,
            prev_frame.T_world_left,
            intr,
            cur_frame.depth_left,
            cur_frame.T_world_left,
            ignore_mask_prev=getattr(prev_frame, "dynamic_mask_left", None),
        )
    else:
        proj, valid = np.zeros((0, 2)), np.zeros(0, bool)
    lp, lc = getattr(prev_frame, "lines_left", None), getattr(cur_frame, "lines_left", None)
    if lp is None or lc is None:  # a source without 2D line GT: line counts only
        return FrameGT(proj, valid)
    ids_p, vis_p = _line_gt(rec.lines_prev, prev_frame)
    ids_c, vis_c = _line_gt(rec.lines_cur, cur_frame)
    return FrameGT(proj, valid, ids_p, ids_c, vis_p, vis_c)


def frame_match_stats(
    rec: FrameRecord, prev_frame: Any = None, cur_frame: Any = None, intr: Any = None
) -> tuple[mt.MatchStats, mt.MatchStats]:
    """Point and line stats of one record; GT parts need both frames (else counts only).
    Line stats include the recall over visible lines when both frames carry contrast."""
    g = frame_gt(rec, prev_frame, cur_frame, intr)
    ps = mt.point_match_stats(rec.kpts_prev, rec.kpts_cur, rec.point_matches, g.proj, g.valid)
    ls = mt.line_match_stats(
        len(rec.lines_prev), len(rec.lines_cur), rec.line_matches, g.ids_prev, g.ids_cur, g.visible_prev, g.visible_cur
    )
    return ps, ls


def frame_match_labels(rec: FrameRecord, prev_frame: Any, cur_frame: Any, intr: Any) -> tuple[np.ndarray, np.ndarray]:
    """Per-match GT labels (1 correct, 0 wrong, -1 ignored) of points and lines."""
    g = frame_gt(rec, prev_frame, cur_frame, intr)
    pl = (
        np.full(len(rec.point_matches), -1, np.int8)
        if g.proj is None or g.valid is None
        else mt.point_match_labels(rec.kpts_cur, rec.point_matches, g.proj, g.valid)
    )
    ll = (
        np.full(len(rec.line_matches), -1, np.int8)
        if g.ids_prev is None or g.ids_cur is None
        else mt.line_match_labels(rec.line_matches, g.ids_prev, g.ids_cur)
    )
    return pl, ll


@dataclass
class StereoLineFrame:
    """Stereo lines of one frame: left lines detected, triangulated, and evaluated on GT."""

    n_left: int
    n_stereo: int
    n_eval: int = 0
    # distances (m) of the evaluated lines' 3D endpoints to their GT 3D line (2 per line);
    # None without 3D line GT
    errors: np.ndarray | None = None

    @property
    def stereo_ratio(self) -> float | None:
        return self.n_stereo / self.n_left if self.n_left else None

    @property
    def median_error(self) -> float | None:
        return float(np.median(self.errors)) if self.errors is not None and len(self.errors) else None


def frame_stereo_lines(rec: FrameRecord, cur_frame: Any, lines3d: Any) -> StereoLineFrame:
    """Stereo line metrics of one frame: stereo ratio (triangulated / detected left lines)
    and, for triangulated lines whose segment carries a GT line id, the distances (m) of
    their 3D endpoints to the GT 3D line (both in the left camera frame).
    ``lines3d``: the sequence's world-frame ``LineSet`` at this frame, or None (no GT)."""
    out = StereoLineFrame(len(rec.lines_cur), len(rec.lines3d_idx))
    lc = getattr(cur_frame, "lines_left", None)
    if lines3d is None or lc is None or out.n_stereo == 0:
        return out
    ids = mt.assign_line_ids(rec.lines_cur[rec.lines3d_idx], lc.segments, lc.line_id)
    pos = {int(g): i for i, g in enumerate(np.asarray(lines3d.line_id).tolist())}
    sel = np.array([i for i, g in enumerate(ids.tolist()) if g in pos], np.int64)
    if len(sel) == 0:
        out.errors = np.zeros(0)
        return out
    T = invert(np.asarray(cur_frame.T_world_left, np.float64))
    gw = np.asarray(lines3d.endpoints, np.float64)[[pos[int(g)] for g in ids[sel]]]  # (E, 2, 3) world
    gc = gw @ T[:3, :3].T + T[:3, 3]
    tri = np.asarray(rec.lines3d_cur, np.float64)[sel]
    out.n_eval = len(sel)
    out.errors = mt.point_line_distance(tri, gc[:, None, 0, :], gc[:, None, 1, :]).reshape(-1)
    return out
