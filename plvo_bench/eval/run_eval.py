"""Evaluation of one VO run: its FrameRecords and trajectory against the sequence's GT.

:func:`evaluate_records` gives the metrics that ``metrics.json`` holds (trajectory,
matching, stereo lines, tracking, timing), one row per frame (``frames.csv``) and the APE
series (``ape.csv``); :func:`write_frames_csv` / :func:`write_ape_csv` write the two CSVs.
The JSON keys and CSV columns are read by reports, the dashboard and ``results/``: keep them.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from ..atomic import atomic_open
from ..errors import PlvoError
from ..gt.visibility import VISIBLE_CONTRAST
from ..vo.types import FrameRecord
from . import matching as mt
from . import trajectory as tr
from .frames import StereoLineFrame, frame_match_stats, frame_stereo_lines, ref_index


@dataclass
class RunEvaluation:
    metrics: dict  # the evaluation part of metrics.json
    frames: list[dict]  # one frames.csv row per record
    ape: dict  # APE series: {"timestamps": (N,), "errors": (N,) m}


class _Frames:
    """Sequence frames read in record order; the reference frame is recent, except a
    keyframe reference, which may be older than the newest four kept."""

    def __init__(self, sequence: Any):
        self.sequence = sequence
        self.cache: dict[int, Any] = {}

    def __call__(self, i: int) -> Any:
        if i not in self.cache:
            self.cache[i] = self.sequence.frame(i)
            for k in sorted(self.cache)[:-4]:
                if k != i:
                    del self.cache[k]
        return self.cache[i]


def _lines3d_at(sequence: Any, i: int) -> Any:
    """The sequence's world-frame GT 3D lines at frame i, None when it has none."""
    try:
        return sequence.lines3d_at(i)
    except (PlvoError, OSError):  # a sequence without 3D line GT: ratios only
        return None


def _frame_total_s(rec: FrameRecord) -> float | None:
    if not rec.timings:
        return None
    return float(rec.timings.get("total", sum(rec.timings.values())))


def evaluate_records(
    records: list[FrameRecord],
    gt_traj: Any,
    est_traj: Any,
    sequence: Any = None,
    align: str = "none",
    progress: bool = False,
    matches_exposed: bool = True,
) -> RunEvaluation:
    """Metrics, frame rows and APE series from records + trajectories (+ sequence for GT).
    ``matches_exposed=False`` (a peer that keeps its matches to itself, ORB-SLAM3): match
    counts, precision and recall are recorded as absent (None), never as a measured 0."""
    traj = tr.evaluate_trajectory(gt_traj, est_traj, align=align)
    series = traj.pop("ape_series")
    ape_at = dict(zip(np.round(series["timestamps"], 9).tolist(), series["errors"].tolist()))
    intr = getattr(sequence, "intrinsics", None) or getattr(getattr(sequence, "rig", None), "intrinsics", None)
    has_l3d = sequence is not None and hasattr(sequence, "lines3d_at")
    frame = _Frames(sequence)
    rows, pts, lns, stereo = [], [], [], []
    for rec in tqdm(records, desc="eval", unit="frame", disable=not progress):
        cur_frame = prev_frame = None
        if sequence is not None:
            prev_frame = frame(ref_index(rec)) if rec.index > 0 else None
            cur_frame = frame(rec.index)
        ps, ls = frame_match_stats(rec, prev_frame, cur_frame, intr)
        sl = frame_stereo_lines(rec, cur_frame, _lines3d_at(sequence, rec.index) if has_l3d else None)
        stereo.append(sl)
        if rec.index > 0:  # frame 0 has nothing to match against (Table II counts pairs)
            pts.append(ps)
            lns.append(ls)
        rows.append(_frame_row(rec, ps, ls, sl, ape_at.get(round(rec.timestamp, 9))))
    metrics = {
        "trajectory": traj,
        "matching": _matching(pts, lns, sequence is not None, matches_exposed),
        "stereo_lines": _stereo_summary(stereo, has_l3d),
        "tracking": _tracking(records),
        "inliers": _inliers(records),
        "timing": _timing(records),
    }
    return RunEvaluation(metrics, rows, series)


def _frame_row(
    rec: FrameRecord, ps: mt.MatchStats, ls: mt.MatchStats, sl: StereoLineFrame, ape_m: float | None
) -> dict:
    row: dict[str, Any] = {
        "index": rec.index,
        "ref_index": ref_index(rec) if rec.index > 0 else "",
        "timestamp": rec.timestamp,
        "status": rec.status,
        "tracked": int(rec.tracked),
    }
    for pre, s in (("pt", ps), ("ln", ls)):
        d = s.to_dict()
        row.update(
            {
                f"{pre}_D": d["detections"],
                f"{pre}_M": d["matches"],
                f"{pre}_evaluable": d["evaluable"],
                f"{pre}_correct": d["correct"],
                f"{pre}_gt_pairs": d["gt_pairs"],
                f"{pre}_recalled": d["recalled"],
                f"{pre}_precision": d["precision"],
                f"{pre}_recall": d["recall"],
            }
        )
    lv = ls.to_dict()
    row.update(
        ln_gt_pairs_visible=lv["gt_pairs_visible"],
        ln_recalled_visible=lv["recalled_visible"],
        ln_recall_visible=lv["recall_visible"],
    )
    row.update(
        n_point_inliers=rec.n_point_inliers,
        n_line_inliers=rec.n_line_inliers,
        n_stereo_points=rec.n_stereo_points,
        n_stereo_lines=rec.n_stereo_lines,
        ape_m=ape_m,
        ln_stereo_ratio=sl.stereo_ratio,
        ln3d_n_eval=sl.n_eval,
        ln3d_err_median_m=sl.median_error,
    )
    row.update({f"t_{k}": v for k, v in sorted(rec.timings.items())})
    return row


_NOT_EXPOSED = ("matches", "evaluable", "correct", "recalled", "match_ratio_pct", "precision", "recall")


def _matching(pts: list[mt.MatchStats], lns: list[mt.MatchStats], gt: bool, exposed: bool = True) -> dict:
    def summary(stats: list[mt.MatchStats]) -> dict:
        d = mt.total(stats).to_dict()
        if not exposed:
            d.update({k: None for k in _NOT_EXPOSED if k in d}, recalled_visible=None, recall_visible=None)
        return d

    return {
        "points": summary(pts),
        "lines": summary(lns),
        "matches_exposed": exposed,
        "gt_evaluated": gt,
        "n_pairs": len(pts),
        "thresholds": {
            "point_px": mt.POINT_PX,
            "line_px": mt.LINE_PX,
            "line_deg": mt.LINE_DEG,
            "line_overlap": mt.LINE_OVERLAP,
            "line_visible_contrast": VISIBLE_CONTRAST,
        },
    }


def _stereo_summary(per_frame: list[StereoLineFrame], gt: bool) -> dict:
    """Stereo lines summed over a run's frames; errors pooled over all evaluated endpoints."""
    n = sum(f.n_left for f in per_frame)
    k = sum(f.n_stereo for f in per_frame)
    errs = [f.errors for f in per_frame if f.errors is not None and len(f.errors)]
    e = np.concatenate(errs) if errs else np.zeros(0)

    def stat(fn: Any) -> float | None:
        return float(fn(e)) if len(e) else None

    return {
        "n_left": int(n),
        "n_stereo": int(k),
        "stereo_ratio": k / n if n else None,
        "gt_evaluated": gt,
        "n_eval_lines": int(sum(f.n_eval for f in per_frame)),
        "err_mean_m": stat(np.mean),
        "err_median_m": stat(np.median),
        "err_rmse_m": float(np.sqrt(np.mean(e**2))) if len(e) else None,
        "err_below_10cm_pct": float(100.0 * np.mean(e <= 0.1)) if len(e) else None,
        "error": "distance of triangulated 3D endpoints to the GT 3D line, left camera frame",
    }


def _tracking(records: list[FrameRecord]) -> dict:
    return {
        "n_frames": len(records),
        "frames_tracked_pct": 100.0 * float(np.mean([r.tracked for r in records])),
        "n_fallback": int(sum(r.status == "fallback" for r in records)),
        "lost_frames": tr.LOST_POLICY,
    }


def _inliers(records: list[FrameRecord]) -> dict:
    """Per kind, the pose solver's inliers over the temporal matches it was given: pooled
    (sum over sum) and the mean of the per-pair ratios, over pairs with at least one match.
    Frame 0 and records without matches (ORB-SLAM3 exposes none) do not count."""
    out: dict[str, dict] = {}
    kinds = (("points", "point_matches", "n_point_inliers"), ("lines", "line_matches", "n_line_inliers"))
    for kind, matches, inl in kinds:
        m = np.array([len(getattr(r, matches)) for r in records if r.index > 0], dtype=np.float64)
        k = np.array([getattr(r, inl) for r in records if r.index > 0], dtype=np.float64)
        has = m > 0
        out[kind] = {
            "n_pairs": int(has.sum()),
            "ratio_pooled": float(k[has].sum() / m[has].sum()) if has.any() else None,
            "ratio_mean": float(np.mean(k[has] / m[has])) if has.any() else None,
        }
    return out


def _timing(records: list[FrameRecord]) -> dict:
    stages = sorted({k for r in records for k in r.timings})
    mean_t = {k: float(np.mean([r.timings[k] for r in records if k in r.timings])) for k in stages}
    totals = [t for t in (_frame_total_s(r) for r in records[1:]) if t is not None]
    return {
        "mean_stage_s": mean_t,
        "mean_frame_s": float(np.mean(totals)) if totals else None,
        "fps": float(1.0 / np.mean(totals)) if totals and np.mean(totals) > 0 else None,
    }


def write_frames_csv(path: str | Path, rows: list[dict]) -> None:
    """One row per frame; the columns are the union of the rows' keys, in first-seen order."""
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with atomic_open(path) as fh:
        wr = csv.DictWriter(fh, fieldnames=keys)
        wr.writeheader()
        for r in rows:
            wr.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in keys})


def write_ape_csv(path: str | Path, series: dict) -> None:
    with atomic_open(path) as fh:
        fh.write("timestamp,ape_m\n")
        for t, e in zip(series["timestamps"], series["errors"]):
            fh.write(f"{t:.9f},{e:.9f}\n")
