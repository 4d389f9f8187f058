"""Precision-recall over a matcher's score threshold and its average precision (AP).

A matcher returns a score per match (``Matches.scores``, higher = more confident; what it
is depends on the matcher, see ``match_score`` on each matcher class). Keeping only the
matches scored >= t gives one (precision, recall) point per threshold t; sweeping t over
every distinct score gives the curve. Matches of equal score enter together (a threshold
cannot split them), so the curve and AP do not depend on how ties are ordered.

* precision(t) = correct / evaluable among the matches scored >= t (ignored matches, those
  GT cannot judge, count neither way: :mod:`plvo_bench.eval.matching`);
* recall(t) = GT pairs among the matches scored >= t / all GT pairs of the pairs
  (``n_gt``: points, the GT pairs of :func:`~plvo_bench.eval.matching.gt_point_pairs`;
  lines, the GT lines visible in both images where the sequence stores line contrast,
  else all GT lines seen in both images). At the lowest threshold both are the
  leaderboard's precision / recall (the recall over visible lines for line matchers).
* AP = sum_k (R_k - R_{k-1}) * max_{k' >= k} P_k', R_0 = 0, over the thresholds in
  descending order: the area under the precision-recall curve with all-points
  interpolation (VOC 2010+ / COCO-style, without COCO's 101-point sampling). A matcher
  never recalls every GT pair, so AP <= its recall ceiling R_max (equal for a perfect
  ranking: every correct match above every wrong one).

Pooled over the pairs of a condition (scores of one matcher are comparable across pairs);
the CI resamples pairs (percentile bootstrap, seeded), as the leaderboard's other CIs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CURVE_POINTS = 33  # points of the PR curve kept in leaderboard.json (a plot, not the AP)


@dataclass(frozen=True)
class RankedMatches:
    """The matches of one pair, ready to rank: score, GT label, whether it is a GT pair."""

    scores: np.ndarray  # (M,) float, higher = more confident
    correct: np.ndarray  # (M,) int8: 1 correct, 0 wrong, -1 ignored
    hit: np.ndarray  # (M,) bool: the match is a GT pair (counts toward recall)
    n_gt: int  # GT pairs of the pair (recall denominator)

    @classmethod
    def empty(cls, n_gt: int = 0) -> "RankedMatches":
        return cls(np.zeros(0), np.zeros(0, np.int8), np.zeros(0, bool), int(n_gt))


@dataclass(frozen=True)
class _Pooled:
    """All pairs' evaluable matches in descending score order, and where each tie group ends."""

    pair: np.ndarray  # (N,) pair index of each match
    correct: np.ndarray  # (N,) float 0/1
    hit: np.ndarray  # (N,) float 0/1
    ends: np.ndarray  # (G,) index of the last match of each distinct score
    thresholds: np.ndarray  # (G,) the distinct scores, descending
    n_gt: np.ndarray  # (pairs,) recall denominators


def _pool(pairs: list[RankedMatches]) -> _Pooled:
    s = [np.asarray(p.scores, np.float64).reshape(-1) for p in pairs]
    c = [np.asarray(p.correct, np.int8).reshape(-1) for p in pairs]
    h = [np.asarray(p.hit, bool).reshape(-1) for p in pairs]
    for k, (a, b, d) in enumerate(zip(s, c, h)):
        if not (len(a) == len(b) == len(d)):
            raise ValueError(f"pair {k}: {len(a)} scores, {len(b)} labels, {len(d)} hit flags")
        if np.any(d & (b != 1)):
            raise ValueError(f"pair {k}: a GT-pair match must be a correct match")
    scores = np.concatenate(s) if s else np.zeros(0)
    correct = np.concatenate(c) if c else np.zeros(0, np.int8)
    hit = np.concatenate(h) if h else np.zeros(0, bool)
    pair = np.concatenate([np.full(len(a), k) for k, a in enumerate(s)]) if s else np.zeros(0, int)
    keep = correct >= 0
    scores, correct, hit, pair = scores[keep], correct[keep], hit[keep], pair[keep]
    order = np.argsort(-scores, kind="stable")
    scores = scores[order]
    last = np.r_[scores[1:] != scores[:-1], True] if len(scores) else np.zeros(0, bool)
    ends = np.flatnonzero(last)
    return _Pooled(
        pair[order],
        correct[order].astype(np.float64),
        hit[order].astype(np.float64),
        ends,
        scores[ends],
        np.array([p.n_gt for p in pairs], np.float64),
    )


def _curve(pl: _Pooled, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(precision, recall) per threshold of the pooled matches, each pair weighted by
    ``w`` (B, pairs): B bootstrap draws (or one row of ones) at once -> (B, G) each."""
    wm = w[:, pl.pair]  # (B, N)
    ev = np.cumsum(wm, axis=1)[:, pl.ends]
    tp = np.cumsum(wm * pl.correct, axis=1)[:, pl.ends]
    hits = np.cumsum(wm * pl.hit, axis=1)[:, pl.ends]
    n_gt = w @ pl.n_gt  # (B,)
    with np.errstate(invalid="ignore", divide="ignore"):
        prec = np.where(ev > 0, tp / ev, 0.0)
        rec = hits / n_gt[:, None]
    return prec, rec


def _ap(prec: np.ndarray, rec: np.ndarray) -> np.ndarray:
    """All-points interpolated AP per row of (B, G) precision / recall."""
    if prec.shape[1] == 0:
        return np.zeros(prec.shape[0])
    interp = np.flip(np.maximum.accumulate(np.flip(prec, 1), axis=1), 1)
    dr = np.diff(np.concatenate([np.zeros((rec.shape[0], 1)), rec], axis=1), axis=1)
    return (dr * interp).sum(1)


def pr_curve(pairs: list[RankedMatches]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(thresholds descending, precision, recall) of the pooled pairs; recall NaN when no
    pair has a GT pair."""
    pl = _pool(pairs)
    p, r = _curve(pl, np.ones((1, len(pairs))))
    return pl.thresholds, p[0], r[0]


def average_precision(pairs: list[RankedMatches]) -> float | None:
    """AP of the pooled pairs (module doc); None when they hold no GT pair."""
    if sum(p.n_gt for p in pairs) <= 0:
        return None
    _, p, r = pr_curve(pairs)
    return float(_ap(p[None], r[None])[0])


def ap_ci(
    pairs: list[RankedMatches], *, level: float = 0.95, n_boot: int = 2000, seed: int = 0, chunk: int = 100
) -> list[float] | None:
    """Percentile-bootstrap CI of the pooled AP, resampling pairs. A draw is a count per
    pair (how often it was drawn), so the matches are sorted once and each draw is one
    weighted cumulative sum. None with < 2 pairs or no GT pair; draws without a GT pair are
    left out (as in :func:`plvo_bench.eval.leaderboard.ratio_ci`)."""
    n = len(pairs)
    if n < 2 or sum(p.n_gt for p in pairs) <= 0:
        return None
    pl = _pool(pairs)
    idx = np.random.default_rng(seed).integers(0, n, size=(n_boot, n))
    aps = []
    for lo in range(0, n_boot, chunk):
        w = np.stack([np.bincount(row, minlength=n) for row in idx[lo : lo + chunk]]).astype(np.float64)
        w = w[w @ pl.n_gt > 0]
        if len(w):
            aps.append(_ap(*_curve(pl, w)))
    a = np.concatenate(aps) if aps else np.zeros(0)
    if not len(a):
        return None
    alpha = (1.0 - level) / 2.0
    lo_, hi_ = np.quantile(a, [alpha, 1.0 - alpha])
    return [float(lo_), float(hi_)]


def curve_json(pairs: list[RankedMatches], points: int = CURVE_POINTS) -> dict | None:
    """The PR curve thinned to at most ``points`` thresholds (evenly over the thresholds,
    the last, lowest one kept: it is the leaderboard's P / R), for plots."""
    if sum(p.n_gt for p in pairs) <= 0:
        return None
    t, p, r = pr_curve(pairs)
    if len(t) == 0:
        return {"threshold": [], "precision": [], "recall": []}
    keep = np.unique(np.rint(np.linspace(0, len(t) - 1, min(points, len(t)))).astype(int))
    return {
        "threshold": [float(x) for x in t[keep]],
        "precision": [float(x) for x in p[keep]],
        "recall": [float(x) for x in r[keep]],
    }
