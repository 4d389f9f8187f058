"""The sort of wrong line matches by kind (plvo_bench.eval.line_errors)."""

from __future__ import annotations

import numpy as np

from plvo_bench.eval import line_errors as le

# One image's GT pieces in 3D (world metres) and their line ids: a reference line, a
# parallel one 0.1 m away, a parallel one 1 m away, a collinear piece, a perpendicular one.
P3D = np.array(
    [
        [[0, 0, 5], [1, 0, 5]],
        [[0, 0.1, 5], [1, 0.1, 5]],
        [[0, 1.0, 5], [1, 1.0, 5]],
        [[2, 0, 5], [3, 0, 5]],
        [[0, 0, 5], [0, 1, 5]],
    ],
    float,
)
IDS = np.array([10, 11, 12, 13, 14])


def _gt(seg_idx, near_ids) -> le.SegmentGT:
    return le.SegmentGT(np.asarray(seg_idx, np.int64), np.asarray(near_ids, np.int64), P3D)


def test_each_kind_is_recognised():
    # image 0: segment 0 on piece 0 (id 10), segment 1 unlabelled but near id 11, segment 2
    # unlabelled and near nothing; image 1: one segment on each piece, then an unlabelled one
    gt0 = _gt([0, -1, -1], [10, 11, -1])
    gt1 = _gt([0, 1, 2, 3, 4, -1], [10, 11, 12, 13, 14, -1])
    ids0, ids1 = np.array([10, -1, -1]), np.array([10, 11, 12, 13, 14, -1])
    m = np.array([[0, 0], [0, 1], [0, 2], [0, 3], [0, 4], [1, 1], [2, 1], [2, 5], [0, 5]])
    got = le.sort_wrong_matches(m, ids0, ids1, gt0, gt1)
    # [0,0] correct; [2,5] both unlabelled: ignored; [0,5] labelled -> unlabelled, image 1's
    # segment near nothing: unlabelled
    assert got == {"near_miss": 1, "unlabelled": 2, "collinear": 1, "parallel": 1, "repetitive": 1, "other": 1}
    assert le.sort_wrong_matches(np.zeros((0, 2)), ids0, ids1, gt0, gt1) == dict.fromkeys(le.KINDS, 0)


def test_thresholds_of_the_geometric_kinds():
    ang, dist = le._parallel_distance(P3D[[0, 0, 0, 0]], P3D[[1, 2, 3, 4]])
    assert np.allclose(dist[:3], [0.1, 1.0, 0.0]) and np.allclose(ang, [0, 0, 0, 90])
    # a line tilted by 4 deg is still parallel, by 6 deg it is not
    for deg, kind in ((4.0, "collinear"), (6.0, "other")):
        t = np.radians(deg)
        q = np.array([[[0, 0, 5], [np.cos(t), np.sin(t), 5]]])
        gt0 = le.SegmentGT(np.array([0]), np.array([10]), P3D[:1])
        gt1 = le.SegmentGT(np.array([0]), np.array([99]), q)
        got = le.sort_wrong_matches(np.array([[0, 0]]), np.array([10]), np.array([99]), gt0, gt1)
        assert got[kind] == 1 and sum(got.values()) == 1


def test_segment_gt_relaxed_rule_catches_a_segment_just_off_the_line():
    gt2d = np.array([[10.0, 10.0, 110.0, 10.0]])
    det = np.array([[10.0, 14.0, 110.0, 14.0], [10.0, 30.0, 110.0, 30.0], [20.0, 11.0, 100.0, 11.0]])
    sg = le.segment_gt(det, gt2d, np.array([7]), P3D[:1])
    assert sg.seg_idx.tolist() == [-1, -1, 0]  # 4 px off fails the 3 px rule
    assert sg.near_ids.tolist() == [7, -1, 7]  # but is within the relaxed 6 px
