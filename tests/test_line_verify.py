"""Geometric verification of temporal line matches (plvo_bench.vo.line_verify)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from plvo_bench.conventions import transform
from plvo_bench.vo import line_verify as lv


def _conf(**kw) -> dict:
    return {**lv.DEFAULT_CONF, "enabled": True, **kw}


def _motion() -> np.ndarray:
    # forward 1.2 m, yaw 3 deg, a little pitch: the motion between two frames of a drive
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("yxz", [3.0, 0.5, 0.0], degrees=True).as_matrix()
    T[:3, 3] = [0.05, 0.0, -1.2]
    return T


def _parallel_pair() -> np.ndarray:
    """Two vertical 3D segments 0.2 m apart side by side, 9 m ahead (ref camera frame)."""
    return np.array([[[-0.1, -1.0, 9.0], [-0.1, 1.0, 9.0]], [[0.1, -1.2, 9.0], [0.1, 0.8, 9.0]]])


def test_swapped_match_of_two_parallel_lines_is_rejected_the_correct_one_kept():
    L_ref = _parallel_pair()
    T = _motion()
    rng = np.random.default_rng(3)
    # each frame triangulates its own lines: the current frame's copy with stereo-like noise,
    # 2 % of depth along the viewing ray (disparity error) and 1 cm across it
    L_cur = transform(T, L_ref)
    ray = L_cur / np.linalg.norm(L_cur, axis=2, keepdims=True)
    L_cur = L_cur + ray * (0.02 * np.linalg.norm(L_cur, axis=2, keepdims=True)) * rng.choice([-1, 1], (2, 2, 1))
    L_cur = L_cur + rng.normal(0, 0.01, L_cur.shape)
    correct = lv.verify_line_matches(L_ref, L_cur, T, _conf())
    swapped = lv.verify_line_matches(L_ref, L_cur[::-1], T, _conf())
    assert correct.tolist() == [True, True]
    assert swapped.tolist() == [False, False]
    # the lateral check alone rejects the swap: depth and angle agree for parallel neighbours
    loose = _conf(max_angle_deg=90.0, max_depth_rel=10.0)
    assert lv.verify_line_matches(L_ref, L_cur[::-1], T, loose).tolist() == [False, False]
    # and with the wrong motion (none) even the correct match fails: the check uses T
    assert not lv.verify_line_matches(L_ref, L_cur, np.eye(4), _conf()).any()


def test_each_tolerance_separates_what_it_is_meant_to():
    L_ref = _parallel_pair()[:1]
    T = _motion()
    base = transform(T, L_ref)
    mid = base.mean(1)[0]
    depth = np.linalg.norm(mid)
    ray = mid / depth
    # a rotated copy (20 deg about the viewing ray): the angle check
    R = Rotation.from_rotvec(np.radians(20.0) * ray).as_matrix()
    rot = (base - mid) @ R.T + mid
    assert not lv.verify_line_matches(L_ref, rot, T, _conf())[0]
    assert lv.verify_line_matches(L_ref, rot, T, _conf(max_angle_deg=21.0))[0]
    # the same line 12 % of its depth further along the ray: within max_depth_rel 0.15,
    # not within 0.10 (what a disparity error does, and no lateral offset at all)
    far = base + 0.12 * depth * ray
    assert lv.verify_line_matches(L_ref, far, T, _conf())[0]
    assert not lv.verify_line_matches(L_ref, far, T, _conf(max_depth_rel=0.10))[0]
    # a collinear segment beside it (repetitive structure): only the overlap check sees it
    d = (base[0, 1] - base[0, 0]) / np.linalg.norm(base[0, 1] - base[0, 0])
    beside = base + 3.0 * d  # 2 m long, shifted 3 m along itself: no overlap
    assert lv.verify_line_matches(L_ref, beside, T, _conf())[0]
    assert not lv.verify_line_matches(L_ref, beside, T, _conf(min_overlap=0.3))[0]
    half = base + 1.0 * d  # half of it overlaps
    assert lv.overlap_fraction(half, base)[0] == pytest.approx(0.5)
    assert lv.verify_line_matches(L_ref, half, T, _conf(min_overlap=0.3))[0]


def test_lines_not_triangulated_follow_unverifiable():
    L_ref = _parallel_pair()
    T = _motion()
    L_cur = transform(T, L_ref)
    L_cur[1] = np.nan
    assert lv.verify_line_matches(L_ref, L_cur, T, _conf()).tolist() == [True, True]
    assert lv.verify_line_matches(L_ref, L_cur, T, _conf(unverifiable="drop")).tolist() == [True, False]


@pytest.mark.parametrize(
    "conf, msg",
    [
        ({"line_verify": {"max_angel_deg": 5.0}}, "unknown key 'line_verify.max_angel_deg'"),
        ({"line_verify": {"max_angle_deg": 120.0}}, "line_verify.max_angle_deg"),
        ({"line_verify": {"enabled": 1}}, "line_verify.enabled"),
        ({"line_verify": {"unverifiable": "maybe"}}, "line_verify.unverifiable"),
    ],
)
def test_config_is_strict(conf, msg):
    from plvo_bench.vo.methods import get_method
    from plvo_bench.vo.pipeline import VOConfigError, vo_sections

    with pytest.raises(VOConfigError, match=msg):
        vo_sections(get_method("orb+lsd-lbd"), conf)


def test_the_vo_hands_the_pose_solver_only_verified_lines():
    """Wiring, on the exact synthetic stereo world of test_vo: at the default tolerances
    the stage keeps nearly every line match (exact images, correct matches) and the
    trajectory stays within test_vo's 2 % bound; with every tolerance at zero and the
    unverifiable dropped, no line match is left."""
    from helpers.stereo_world import make_sequence

    from plvo_bench.vo import run_vo

    seq = make_sequence(5, seed=0)
    off = run_vo(seq, "orb+lsd-lbd", "both", progress=False)
    on = run_vo(seq, "orb+lsd-lbd", "both", progress=False, config={"line_verify": {"enabled": True}})
    shut = {"enabled": True, "max_angle_deg": 0.0, "max_lateral_m": 0.0, "lateral_per_m": 0.0, "unverifiable": "drop"}
    none = run_vo(seq, "orb+lsd-lbd", "both", progress=False, config={"line_verify": shut})
    n_off, n_on = (sum(len(r.line_matches) for r in res.records[1:]) for res in (off, on))
    assert n_off > 20 and n_on >= 0.9 * n_off, (n_off, n_on)
    assert sum(len(r.line_matches) for r in none.records[1:]) == 0
    e = np.linalg.norm(on.T_world_left[:, :3, 3] - seq.poses_left[:, :3, 3], axis=1)
    assert np.sqrt(np.mean(e**2)) < 0.02 * seq.path_length
    assert on.config["line_verify"]["enabled"] is True
