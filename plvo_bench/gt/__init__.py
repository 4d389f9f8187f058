"""Exact ground truth derived from the renderer's depth and the world's 3D lines."""

from .correspondences import (
    IGNORE,
    UNMATCHED,
    MatchLabels,
    Reprojection,
    gt_line_matches,
    gt_point_matches,
    keypoint_match_labels,
    reproject_points,
    sample_depth,
)
from .lines2d import Lines2D, project_lines

__all__ = [
    "Lines2D",
    "project_lines",
    "gt_point_matches",
    "reproject_points",
    "sample_depth",
    "keypoint_match_labels",
    "MatchLabels",
    "Reprojection",
    "gt_line_matches",
    "UNMATCHED",
    "IGNORE",
]
