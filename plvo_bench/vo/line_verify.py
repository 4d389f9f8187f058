"""Geometric verification of temporal line matches (issue 26, item 3).

The wrong line matches that survive Method 2's L-point vote are mostly lines < 0.3 m apart
and parallel, or repetitive structure: their L-points vote consistently for the wrong line,
and an epipolar filter on L-points cannot see it (L-points of one line match *along* the
line). Whole lines can be checked instead. Each frame triangulates its own lines by stereo;
a match ref line a <-> cur line b is kept when a's 3D segment, moved by the tracked motion
``T_cur_ref`` (the VO's own estimate, never GT), agrees with b's:

* direction: the angle between the two 3D directions, seen across the viewing ray (their
  parts along the ray dropped: a stereo line's depth gradient is its least certain part),
  <= ``max_angle_deg``;
* lateral offset: the distance of one line from the viewing ray through the other's
  midpoint, <= ``max_lateral_m + lateral_per_m * depth``. Across the ray,
  stereo is as precise as the image (a pixel at depth z is z / f metres), so lines
  0.2 m apart side by side are told apart at the depths where lines are triangulated;
* depth offset: the depth difference of the two lines on that ray <= ``max_depth_rel * depth``.
  Along the ray a stereo line is only as good as its disparity (the error grows as z^2),
  so that part gets a tolerance of its own, relative to the depth;
* overlap (``min_overlap`` > 0): the moved segment and b's, projected on b's line, overlap
  by at least this fraction of the shorter one (repetitive structure: a window edge
  matched to the next window's lies on a parallel line *and* beside it).

The offsets are taken both ways (on the ray through a's midpoint and through b's) and the
larger counts. A match whose lines are not both triangulated cannot be checked:
``unverifiable`` says whether it is kept.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..conventions import transform
from .geometry import closest_on_lines_to_rays

DEFAULT_CONF: dict[str, Any] = {
    # Off by default: measured on a 10-frame 640x480 render of scenarios/default.toml (mask gt,
    # 9 pairs per condition, line matches handed to the pose solver, eval/matching.py), line
    # precision / recall % without -> with the stage: method2 clear 94.2 / 36.0 -> 94.5 /
    # 35.6, fog 100 / 38.1 unchanged, night 92.5 / 34.4 -> 92.4 / 33.6; orb+lsd-lbd clear
    # 91.3 / 35.5 -> 93.5 / 34.9, fog 100 / 44.5 -> 100 / 44.0, night 89.8 / 36.7 -> 91.1 /
    # 35.5; ATE unchanged (+-0.3 mm). min_overlap 0.3 changed one match. The pose solver's
    # robust line residuals already drop most of what the stage rejects.
    "enabled": False,
    "max_angle_deg": 10.0,
    "max_lateral_m": 0.05,
    "lateral_per_m": 0.01,  # 0.01 m per metre of depth: ~5 px at f = 500 px
    "max_depth_rel": 0.15,
    "min_overlap": 0.0,
    "unverifiable": "keep",  # "keep" | "drop": matches whose lines are not both triangulated
}
CONF_RANGES: dict[str, tuple[float, float]] = {
    "max_angle_deg": (0.0, 90.0),
    "max_lateral_m": (0.0, 100.0),
    "lateral_per_m": (0.0, 10.0),
    "max_depth_rel": (0.0, 10.0),
    "min_overlap": (0.0, 1.0),
}
UNVERIFIABLE = ("keep", "drop")


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _offset(mid: np.ndarray, p0: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lateral, along-ray) offsets of the infinite lines (p0, d) from the points ``mid``
    (camera frame), taken on the viewing ray through ``mid``: the point of the line
    closest to that ray is its distance from the ray (lateral: what the image sees, a
    pixel per z / f metres) and its depth difference to ``mid`` along the ray (what the
    disparity sees). A tilt in depth of the line (its least certain part) moves the
    along-ray part only."""
    q = closest_on_lines_to_rays(p0, d, mid)
    e = q - mid
    ray = _unit(mid)
    along = np.sum(e * ray, 1)
    lateral = np.linalg.norm(e - along[:, None] * ray, axis=1)
    return lateral, np.abs(along)


def across_ray_angle_deg(da: np.ndarray, db: np.ndarray, ray: np.ndarray) -> np.ndarray:
    """(K,) angle between unit directions da and db (K, 3) seen across ``ray``: their parts
    along the ray are dropped first. A stereo line's direction is off mostly along the ray
    (the depth gradient along it comes from disparities): measured on the exact synthetic
    world of test_vo, correct ORB + LSD/LBD matches had full 3D angles of 9 / 24 / 44 deg
    (median / 75th / 90th percentile)."""
    pa = _unit(da - np.sum(da * ray, 1, keepdims=True) * ray)
    pb = _unit(db - np.sum(db * ray, 1, keepdims=True) * ray)
    return np.degrees(np.arccos(np.clip(np.abs(np.sum(pa * pb, 1)), 0.0, 1.0)))


def overlap_fraction(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """(K,) overlap of segments A (K, 2, 3) and B, both projected on B's line, over the
    shorter projected length (0 where either is degenerate)."""
    d = _unit(B[:, 1] - B[:, 0])
    ta = np.sum((A - B[:, :1]) * d[:, None], 2)  # (K, 2)
    tb = np.sum((B - B[:, :1]) * d[:, None], 2)
    lo = np.maximum(ta.min(1), tb.min(1))
    hi = np.minimum(ta.max(1), tb.max(1))
    shorter = np.minimum(np.ptp(ta, 1), np.ptp(tb, 1))
    return np.where(shorter > 1e-9, np.clip(hi - lo, 0.0, None) / np.maximum(shorter, 1e-9), 0.0)


def verify_line_matches(L_ref: np.ndarray, L_cur: np.ndarray, T_cur_ref: np.ndarray, conf: dict) -> np.ndarray:
    """(K,) bool: which matches L_ref[k] <-> L_cur[k] agree in 3D after ``T_cur_ref``.

    ``L_ref`` / ``L_cur``: (K, 2, 3) stereo 3D segments (endpoints) in each frame's left
    camera frame, NaN where a line was not triangulated; ``conf``: a checked
    :data:`DEFAULT_CONF` (``enabled`` is the caller's business)."""
    L_ref = np.asarray(L_ref, np.float64).reshape(-1, 2, 3)
    B = np.asarray(L_cur, np.float64).reshape(-1, 2, 3)
    A = transform(np.asarray(T_cur_ref, np.float64), L_ref.reshape(-1, 3)).reshape(-1, 2, 3)
    known = np.isfinite(A).all((1, 2)) & np.isfinite(B).all((1, 2))
    out = np.full(len(B), conf["unverifiable"] == "keep")
    if not known.any():
        return out
    A, B = A[known], B[known]
    da, db = _unit(A[:, 1] - A[:, 0]), _unit(B[:, 1] - B[:, 0])
    ma, mb = A.mean(1), B.mean(1)
    angle = across_ray_angle_deg(da, db, _unit(mb))
    lat_b, dep_b = _offset(mb, A[:, 0], da)  # b's midpoint off a's line, along b's ray
    lat_a, dep_a = _offset(ma, B[:, 0], db)
    za, zb = np.linalg.norm(ma, axis=1), np.linalg.norm(mb, axis=1)
    lat_ok = (lat_b <= conf["max_lateral_m"] + conf["lateral_per_m"] * zb) & (
        lat_a <= conf["max_lateral_m"] + conf["lateral_per_m"] * za
    )
    dep_ok = (dep_b <= conf["max_depth_rel"] * zb) & (dep_a <= conf["max_depth_rel"] * za)
    ok = (angle <= conf["max_angle_deg"]) & lat_ok & dep_ok
    if conf["min_overlap"] > 0:
        ok &= overlap_fraction(A, B) >= conf["min_overlap"]
    out[known] = ok
    return out
