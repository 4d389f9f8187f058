"""Segment errors, GT-restarted drift windows, lost-frame filling and inlier ratios
(plvo_bench/eval/trajectory.py, run_eval.py), each checked against a drift whose error is
known in closed form."""

from __future__ import annotations

import numpy as np
import pytest

from plvo_bench.eval import trajectory as tr
from plvo_bench.eval.run_eval import _inliers
from plvo_bench.vo.types import FrameRecord


def _straight(n: int, step: float = 1.0) -> np.ndarray:
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 0, 3] = step * np.arange(n)
    return T


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _chain(n: int, step: float, yaw_deg: float) -> np.ndarray:
    """Poses of a body that moves ``step`` m forward (its x) and turns ``yaw_deg`` per frame."""
    d = np.eye(4)
    d[:3, :3] = rot_z(np.radians(yaw_deg))
    d[0, 3] = step
    out = [np.eye(4)]
    for _ in range(n - 1):
        out.append(out[-1] @ d)
    return np.stack(out)


def test_segments_of_a_scale_error_are_its_percentage():
    """Estimate 1 % too long per step on a 120 m straight: every segment's translation error
    is exactly 1 % of its length, whatever the length, and no rotation error."""
    G = _straight(121)
    E = _straight(121, 1.01)
    s = tr.kitti_segments(G, E)
    assert s["lengths_m"] == [10.0, 20.0, 40.0]  # 80 m > half of 120 m
    assert s["trans_pct"] == pytest.approx(1.0, abs=1e-9) and s["rot_deg_per_100m"] == pytest.approx(0.0, abs=1e-6)
    # every start frame with the length ahead of it: 111 + 101 + 81
    assert s["n_segments"] == 111 + 101 + 81 and s["per_length"]["40m"]["n"] == 81


def test_segments_of_a_yaw_bias_and_short_drive_fractions():
    """A constant 0.1 deg per 1 m frame of extra yaw: each L m segment turns 0.1 L deg too far,
    i.e. 10 deg / 100 m for every length; a 8 m drive falls back to fractions of its path."""
    G, E = _straight(161), _chain(161, 1.0, 0.1)
    s = tr.kitti_segments(G, E)
    assert s["lengths_m"] == [10.0, 20.0, 40.0, 80.0]
    assert s["rot_deg_per_100m"] == pytest.approx(10.0, rel=1e-6)
    short = tr.kitti_segments(_straight(9), _straight(9, 1.02))
    assert short["lengths_m"] == [1.0, 2.0, 4.0] and "fractions" in short["length_rule"]
    assert short["trans_pct"] == pytest.approx(2.0, abs=1e-9)


def test_drift_windows_restart_where_ate_grows():
    """Under a constant per-frame yaw bias the open-loop ATE grows with the drive, while each
    GT-restarted 10-frame window sees the same error: its mean equals the first window's, and
    its translation error is the chord of the window's arc (computed here independently)."""
    G, E = _straight(101), _chain(101, 1.0, 0.2)
    w = tr.drift_windows(G, E)
    assert (w["window_frames"], w["n_windows"]) == (10, 10)
    # one window: the estimate's end point after 10 unit steps turning 0.2 deg each, vs (10, 0)
    a = np.radians(0.2) * np.arange(10)
    end = np.array([np.cos(a).sum(), np.sin(a).sum()])
    chord_err = np.linalg.norm(end - [10.0, 0.0])
    assert w["trans_m"] == pytest.approx(chord_err, rel=1e-9)
    assert w["trans_pct"] == pytest.approx(100 * chord_err / 10.0, rel=1e-9)
    assert w["rot_deg"] == pytest.approx(2.0, rel=1e-9) and w["rot_deg_per_100m"] == pytest.approx(20.0, rel=1e-9)
    ate_end = np.linalg.norm(E[-1, :3, 3] - G[-1, :3, 3])
    assert ate_end > 10 * w["trans_m"]  # open loop: the errors compound
    tiny = tr.drift_windows(_straight(3), _straight(3, 1.1))
    assert tiny["window_frames"] == 2 and tiny["trans_pct"] == pytest.approx(10.0)


def _traj(ts, poses):
    return tr.to_evo(np.asarray(ts, float), np.asarray(poses))


def test_missing_frames_are_held_and_never_lower_the_error():
    """An estimate that drops the frames where it was lost gets them back at its last pose:
    the ATE counts them (here: higher than over the frames it kept)."""
    G = _straight(10)
    E = _straight(10, 1.05)
    keep = [0, 1, 2, 3, 8, 9]
    gt, est = _traj(np.arange(10) * 0.1, G), _traj(np.arange(10)[keep] * 0.1, E[keep])
    filled, n = tr.fill_lost(gt, est)
    assert n == 4 and np.allclose(np.asarray(filled.poses_se3)[4:8], E[3])  # held at frame 3
    full = tr.evaluate_trajectory(gt, est)
    assert full["n_poses"] == 10 and full["lost_frames"]["n_filled"] == 4
    kept_only = tr.ape(*tr.associate(gt, est))["rmse"]
    assert full["ate"]["rmse"] > kept_only
    same, n0 = tr.fill_lost(gt, _traj(np.arange(10) * 0.1, E))
    assert n0 == 0 and np.allclose(np.asarray(same.poses_se3), E)


def test_inlier_ratios_pooled_and_per_pair():
    recs = [FrameRecord(index=0, timestamp=0.0, status="init")]
    for i, (m, k) in enumerate([(10, 5), (20, 20), (0, 0)], start=1):
        r = FrameRecord(index=i, timestamp=0.1 * i, status="ok")
        r.point_matches = np.zeros((m, 2), np.int64)
        r.n_point_inliers = k
        recs.append(r)
    out = _inliers(recs)
    assert out["points"] == {"n_pairs": 2, "ratio_pooled": pytest.approx(25 / 30), "ratio_mean": pytest.approx(0.75)}
    assert out["lines"] == {"n_pairs": 0, "ratio_pooled": None, "ratio_mean": None}
