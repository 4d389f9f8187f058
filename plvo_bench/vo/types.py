"""Plain data produced by a VO run and consumed by evaluation and reports."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class FrameRecord:
    """What one VO step saw and did (frame ``index`` against the previous frame).

    Keypoints/segments are in the *left* image, OpenCV pixels. ``point_matches`` and
    ``line_matches`` index into (prev, cur) arrays and are the temporal matches the
    pose solver was given (before RANSAC); ``*_inliers`` count those it kept.
    """

    index: int
    timestamp: float
    status: str  # "init" | "ok" | "fallback" (tracking lost: constant velocity used)
    kpts_prev: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.float32))
    kpts_cur: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.float32))
    point_matches: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    lines_prev: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.float32))
    lines_cur: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.float32))
    line_matches: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    point_scores: np.ndarray | None = None  # (M,) match confidence, optional
    line_scores: np.ndarray | None = None  # (K,) match confidence, optional
    n_point_inliers: int = 0
    n_line_inliers: int = 0
    n_stereo_points: int = 0  # current-frame points with a valid 3D position
    n_stereo_lines: int = 0  # current-frame lines with a valid 3D line
    timings: dict[str, float] = field(default_factory=dict)  # stage -> seconds
    ref_index: int | None = None  # frame the *_prev arrays belong to (previous frame or keyframe)
    # current frame's triangulated stereo lines: 3D endpoints (K, 2, 3) in the left camera
    # frame (metres) of the segments lines_cur[lines3d_idx]
    lines3d_idx: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    lines3d_cur: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 3), np.float64))

    @property
    def tracked(self) -> bool:
        return self.status in ("init", "ok")

    @property
    def n_points(self) -> int:
        return int(len(self.kpts_cur))

    @property
    def n_lines(self) -> int:
        return int(len(self.lines_cur))


@dataclass
class VOResult:
    method: str
    mode: str  # points | lines | both
    mask: str  # none | gt
    timestamps: np.ndarray  # (N,)
    T_world_left: np.ndarray  # (N, 4, 4) estimated left-camera poses, frame 0 = GT start pose
    records: list[FrameRecord]
    config: dict = field(default_factory=dict)
