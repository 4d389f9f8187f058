"""A run's metrics.json in miniature: every section run_metrics reads, for the metric catalogue tests."""

from __future__ import annotations

SAMPLE_RUN_METRICS = {
    "mode": "both",
    "trajectory": {
        "ate": {"rmse": 0.1},
        "rpe_distance": {"10m": {"trans_pct": 1.0, "rot_deg_per_100m": 2.0}},
        "segments": {"trans_pct": 1.0, "rot_deg_per_100m": 1.0},
        "drift_window": {"trans_pct": 1.0, "rot_deg_per_100m": 1.0},
    },
    "tracking": {"frames_tracked_pct": 90.0, "n_frames": 5},
    "inliers": {"points": {"ratio_pooled": 0.5}, "lines": {"ratio_pooled": 0.4}},
    "matching": {
        "n_pairs": 4,
        "gt_evaluated": True,
        "points": {"detections": 8, "matches": 4, "precision": 0.5, "recall": 0.2},
        "lines": {"detections": 8, "matches": 4, "precision": 0.5, "recall": 0.2},
    },
    "timing": {"fps": 10.0},
}
