"""PR curve / AP over the match score (plvo_bench.eval.curves) and the relative-pose AUC
(plvo_bench.eval.pose_auc), on hand-computed and synthetic cases."""

from __future__ import annotations

import numpy as np
import pytest

from plvo_bench.eval import curves as cv
from plvo_bench.eval import matching as mt
from plvo_bench.eval import pose_auc as pa


def _pair(scores, correct, n_gt, hit=None) -> cv.RankedMatches:
    c = np.asarray(correct, np.int8)
    return cv.RankedMatches(np.asarray(scores, float), c, c == 1 if hit is None else np.asarray(hit, bool), n_gt)


def test_ap_hand_computed():
    # ranks: T F T T F, 4 GT pairs. (P, R) per threshold: (1, .25) (.5, .25) (.667, .5) (.75, .75) (.6, .75);
    # interpolated P at the recall steps .25 / .5 / .75: 1, .75, .75 -> AP = .25 + .25 * .75 + .25 * .75
    p = _pair([0.9, 0.8, 0.7, 0.6, 0.5], [1, 0, 1, 1, 0], 4)
    assert cv.average_precision([p]) == pytest.approx(0.625)
    t, prec, rec = cv.pr_curve([p])
    assert list(t) == [0.9, 0.8, 0.7, 0.6, 0.5]
    assert prec[-1] == pytest.approx(3 / 5) and rec[-1] == pytest.approx(3 / 4)  # the leaderboard's P / R
    # ignored matches (-1) count neither way: inserting one anywhere changes nothing
    q = _pair([0.9, 0.85, 0.8, 0.7, 0.6, 0.5], [1, -1, 0, 1, 1, 0], 4)
    assert cv.average_precision([q]) == pytest.approx(0.625)


def test_ap_ties_enter_together_and_pairs_pool():
    # one threshold holds a correct and a wrong match: P .5, R .5 whatever their order
    assert cv.average_precision([_pair([0.9, 0.9], [1, 0], 2)]) == pytest.approx(0.25)
    assert cv.average_precision([_pair([0.9, 0.9], [0, 1], 2)]) == pytest.approx(0.25)
    # pooling: the hand-computed example split over two pairs (recall denominators add up)
    a, b = _pair([0.9, 0.7], [1, 1], 2), _pair([0.8, 0.6, 0.5], [0, 1, 0], 2)
    assert cv.average_precision([a, b]) == pytest.approx(0.625)
    assert cv.average_precision([_pair([], [], 0)]) is None  # no GT pair: undefined, not 0
    assert cv.average_precision([_pair([0.5], [0], 3)]) == 0.0  # GT but nothing right: a real 0


def test_perfect_ranking_reaches_the_recall_ceiling_and_shuffles_never_beat_it():
    rng = np.random.default_rng(3)
    labels = rng.choice(np.array([1, 0, -1], np.int8), size=60, p=[0.5, 0.4, 0.1])
    n_gt = int((labels == 1).sum()) + 7  # some GT pairs never matched: R_max < 1
    r_max = (labels == 1).sum() / n_gt
    perfect = np.where(labels == 1, 1.0, 0.0) + rng.uniform(0, 0.5, len(labels))  # every correct above every wrong
    best = cv.average_precision([_pair(perfect, labels, n_gt)])
    assert best == pytest.approx(r_max)
    for _ in range(50):
        ap = cv.average_precision([_pair(rng.permutation(perfect), labels, n_gt)])
        assert ap <= best + 1e-12
    worst = np.where(labels == 1, 0.0, 1.0) + rng.uniform(0, 0.5, len(labels))
    assert cv.average_precision([_pair(worst, labels, n_gt)]) < 0.8 * best


def test_ap_ci_resamples_pairs_and_is_seeded():
    rng = np.random.default_rng(0)
    pairs = [_pair(rng.uniform(size=20), rng.choice(np.array([1, 0], np.int8), 20), 15) for _ in range(12)]
    ap = cv.average_precision(pairs)
    ci = cv.ap_ci(pairs, n_boot=400)
    assert ci is not None and ci[0] < ap < ci[1] and ci[1] - ci[0] < 0.3
    assert cv.ap_ci(pairs, n_boot=400) == ci
    assert cv.ap_ci(pairs[:1]) is None
    # the weighted form is the plain AP of the drawn pairs: a draw of pairs 0, 0, 3
    pl = cv._pool(pairs)
    w = np.zeros((1, len(pairs)))
    w[0, 0], w[0, 3] = 2, 1
    drawn = [pairs[0], pairs[0], pairs[3]]
    assert cv._ap(*cv._curve(pl, w))[0] == pytest.approx(cv.average_precision(drawn))


def test_hits_are_the_recall_counts():
    """Summed hit flags / GT counts equal point_match_stats' / line_match_stats' recall counts."""
    rng = np.random.default_rng(1)
    kp0 = rng.uniform(0, 100, (40, 2))
    proj = kp0 + rng.normal(0, 1.0, kp0.shape)
    valid = rng.uniform(size=40) > 0.2
    kp1 = proj[rng.permutation(40)] + rng.normal(0, 0.5, kp0.shape)
    m = np.stack([np.arange(40), rng.permutation(40)], 1)
    m[:20, 1] = np.argmin(np.linalg.norm(proj[:20, None] - kp1[None], axis=2), 1)
    s = mt.point_match_stats(kp0, kp1, m, proj, valid)
    hit, n_gt = mt.point_match_hits(m, proj, valid, kp1)
    assert n_gt == s.gt_pairs and hit.sum() == s.recalled > 5
    ids0, ids1 = rng.integers(-1, 8, 30), rng.integers(-1, 8, 25)
    vis0, vis1 = rng.uniform(size=30) > 0.3, rng.uniform(size=25) > 0.3
    lm = np.stack([rng.integers(0, 30, 40), rng.integers(0, 25, 40)], 1)  # not one-to-one
    ls = mt.line_match_stats(30, 25, lm, ids0, ids1, vis0, vis1)
    lh, ln = mt.line_match_hits(lm, rng.uniform(size=40), ids0, ids1, vis0, vis1)
    assert ln == ls.gt_pairs_visible and lh.sum() == ls.recalled_visible > 0
    lh, ln = mt.line_match_hits(lm, rng.uniform(size=40), ids0, ids1)
    assert ln == ls.gt_pairs and lh.sum() == ls.recalled


# ----------------------------------------------------------------------------- pose


def _scene(n=150, seed=0, yaw_deg=4.0, t=(0.3, 0.05, 1.0)):
    """Points in front of camera 0, projected into camera 0 and a moved camera 1."""
    rng = np.random.default_rng(seed)
    K = np.array([[200.0, 0, 160.0], [0, 200.0, 120.0], [0, 0, 1]])
    P = np.c_[rng.uniform(-6, 6, n), rng.uniform(-3, 3, n), rng.uniform(6, 30, n)]
    a = np.radians(yaw_deg)
    T_w1 = np.eye(4)
    T_w1[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    T_w1[:3, 3] = t
    T_1_0 = pa.relative_gt(np.eye(4), T_w1)
    P1 = P @ T_1_0[:3, :3].T + T_1_0[:3, 3]

    def proj(X):
        x = X @ K.T
        return x[:, :2] / x[:, 2:]

    return proj(P), proj(P1), K, T_1_0


def test_exact_correspondences_give_the_gt_pose():
    xy0, xy1, K, T = _scene()
    err = pa.pose_error_deg(xy0, xy1, K, T)
    assert err is not None and err < 0.05
    assert pa.pose_auc([err] * 4) == pytest.approx([1.0, 1.0, 1.0], abs=0.01)
    assert pa.pose_error_deg(xy0, xy1, K, T, seed=0) == err  # seeded: reruns agree
    assert pa.pose_error_deg(xy0[:4], xy1[:4], K, T) == np.inf  # < 5 matches: failed
    no_baseline = np.eye(4)
    assert pa.pose_error_deg(xy0, xy0, K, no_baseline) is None  # two conditions of one frame


def test_an_opencv_error_is_a_failed_pair(monkeypatch):
    """Degenerate matches make OpenCV's solver assert (seen on the tiny render): a failed
    pair (infinite error), not a crash of the leaderboard."""
    import cv2

    xy0, xy1, K, T = _scene()

    def boom(*a, **k):
        raise cv2.error("solvePoly: degenerate")

    monkeypatch.setattr(pa.cv2, "findEssentialMat", boom)
    assert pa.pose_error_deg(xy0, xy1, K, T) == np.inf


def test_noise_and_outliers_cost_accuracy():
    xy0, xy1, K, T = _scene(seed=2)
    rng = np.random.default_rng(5)
    errs = {}
    for sigma, out in ((0.0, 0.0), (0.5, 0.2), (2.0, 0.4)):
        noisy = xy1 + rng.normal(0, sigma, xy1.shape)
        k = int(out * len(noisy))
        noisy[:k] = rng.uniform(0, 320, (k, 2))  # outliers anywhere in the image
        errs[sigma] = pa.pose_error_deg(xy0, noisy, K, T)
    assert errs[0.0] < 0.05 < errs[0.5] < 5.0  # RANSAC rejects the outliers; noise moves the pose
    assert errs[2.0] > errs[0.5]


def test_pose_auc_is_glue_factory_trapezoid():
    """Against an independent closed form: the trapezoid over (e_k, k/n) equals the step
    integral mean(max(0, t - e) / t) plus half a step per sorted error, e_max(< t) / (2 n t)."""
    e = np.array([0.5, 1.0, 3.0, 7.0, 12.0, 25.0, np.inf])
    got = pa.pose_auc(e)
    for t, a in zip(pa.AUC_DEG, got):
        below = e[e < t]
        closed = np.mean(np.clip(t - e, 0, None) / t) + (below.max() if len(below) else 0.0) / (2 * len(e) * t)
        assert a == pytest.approx(closed)
    assert pa.pose_auc([np.inf, np.inf]) == [0.0, 0.0, 0.0]
    ci = pa.pose_auc_ci(e, n_boot=300)
    assert all(lo <= a <= hi for a, (lo, hi) in zip(got, ci))


def test_vote_score_ranks_support_first():
    """L-point vote matchers score by vote support: more votes always rank higher, the
    majority share only breaks ties; in (0, 1)."""
    from plvo_bench.learned.line_vote import vote_score

    votes = np.array([2, 2, 3, 3, 10])
    ratio = np.array([0.6, 1.0, 0.51, 0.9, 0.55])
    s = vote_score(votes, ratio)
    assert list(np.argsort(s)) == [0, 1, 2, 3, 4]
    assert ((s > 0) & (s < 1)).all()
