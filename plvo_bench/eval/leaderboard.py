"""Scoring of the matcher-only leaderboard (``plvo-bench leaderboard``): frame pairs, the GT of
a pair, per-matcher sums and their bootstrap confidence intervals.

The rules are those of :mod:`plvo_bench.eval.matching` (points: GT reprojection within
``POINT_PX``; lines: GT line ids), so a leaderboard cell and the report's Table II count
alike. Precision and recall come from counts summed over the pairs; their CI resamples
pairs (the unit that is drawn). Each cell also ranks the matches by the matcher's score:
the precision-recall curve over the score threshold and its average precision
(:mod:`plvo_bench.eval.curves`; AP is the headline line metric), and for point matchers the
relative-pose AUC (:mod:`plvo_bench.eval.pose_auc`). No I/O here; the harness runs the matchers.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import PlvoError
from . import curves as cv
from . import line_errors as le
from . import matching as mt
from . import pose_auc as pa

CI_LEVEL = 0.95
CI_BOOT = 2000
CI_SEED = 0  # fixed: rerunning the leaderboard gives the same CIs


class LeaderboardError(PlvoError):
    pass


def pair_indices(
    n_frames: int, gap: int, max_pairs: int | None, *, min_gap: int = 1, key: str = "gap"
) -> list[tuple[int, int]]:
    """``(i, i + gap)`` for every i; ``max_pairs`` keeps that many, evenly spread. A
    cross-condition track pairs two sequences, so its gap may be 0 (``min_gap=0``)."""
    if gap < min_gap:
        raise LeaderboardError(f"leaderboard: key '{key}': expected an integer >= {min_gap}, got {gap}")
    if max_pairs is not None and max_pairs < 1:
        raise LeaderboardError(f"leaderboard: key 'max_pairs': expected an integer >= 1, got {max_pairs}")
    starts = np.arange(max(n_frames - gap, 0))
    if max_pairs is not None and len(starts) > max_pairs:
        starts = np.unique(np.rint(np.linspace(0, len(starts) - 1, max_pairs)).astype(int))
    return [(int(i), int(i) + gap) for i in starts]


def pair_point_gt(
    xy0: np.ndarray,
    depth0: np.ndarray,
    T0: np.ndarray,
    dynamic0: np.ndarray | None,
    intr: Any,
    depth1: np.ndarray,
    T1: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """(proj, valid): GT reprojection of the first image's keypoints into the second; points
    on moving objects (``dynamic0``) are not valid."""
    if not len(xy0):
        return np.zeros((0, 2)), np.zeros(0, bool)
    return mt.reproject_points(xy0, depth0, T0, intr, depth1, T1, ignore_mask_prev=dynamic0)


def ratio_ci(
    num: list[int], den: list[int], *, level: float = CI_LEVEL, n_boot: int = CI_BOOT, seed: int = CI_SEED
) -> list[float] | None:
    """Percentile-bootstrap CI of sum(num) / sum(den) resampling pairs (the unit that is
    drawn: features of one pair are not independent). None with < 2 pairs or sum(den) = 0."""
    n_, d_ = np.asarray(num, np.float64), np.asarray(den, np.float64)
    if len(n_) < 2 or d_.sum() <= 0:
        return None
    idx = np.random.default_rng(seed).integers(0, len(n_), size=(n_boot, len(n_)))
    dn = d_[idx].sum(1)
    r = n_[idx].sum(1)[dn > 0] / dn[dn > 0]
    alpha = (1.0 - level) / 2.0
    lo, hi = np.quantile(r, [alpha, 1.0 - alpha])
    return [float(lo), float(hi)]


NO_SCORE = "the matcher gives no match score to rank by"


@dataclass
class MatcherScores:
    """One matcher on one sequence (or cross-condition track): the match stats, the ranked
    matches of every pair (PR curve, AP), the point pairs' relative-pose errors and the
    matcher's seconds per pair."""

    stats: list[mt.MatchStats] = field(default_factory=list)
    times: list[float] = field(default_factory=list)
    wrong_kinds: dict[str, int] | None = None  # lines with 3D GT: wrong matches by kind
    ranked: list[cv.RankedMatches] = field(default_factory=list)
    unranked: bool = False  # some pair came without match scores: no AP
    visible_gt: bool = True  # lines: every pair had visibility (AP over visible GT lines)
    pose_errors: list[float] = field(default_factory=list)  # per evaluable pair (inf: failed)
    pose_skipped: int = 0  # pairs without baseline: no pose error
    kind: str = "points"  # set by add_points / add_lines

    def add_points(
        self,
        xy0: np.ndarray,
        xy1: np.ndarray,
        matches: np.ndarray,
        gt: tuple[np.ndarray, np.ndarray],
        seconds: float | None,
        scores: np.ndarray | None = None,
        pose: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        """``seconds`` None: not timed (an external matches file); ``scores``: the matcher's
        per-match scores (None: unranked); ``pose``: (K, T_cam1_cam0), to estimate the
        relative pose from the matches."""
        self.kind = "points"
        if seconds is not None:
            self.times.append(seconds)
        self.stats.append(mt.point_match_stats(xy0, xy1, matches, *gt))
        m = np.asarray(matches, np.int64).reshape(-1, 2)
        hit, n_gt = mt.point_match_hits(m, gt[0], gt[1], xy1)
        self._rank(scores, mt.point_match_labels(xy1, m, *gt), hit, n_gt)
        if pose is not None:
            err = pa.pose_error_deg(xy0[m[:, 0]], xy1[m[:, 1]], pose[0], pose[1], seed=len(self.stats) - 1)
            if err is None:
                self.pose_skipped += 1
            else:
                self.pose_errors.append(err)

    def add_lines(
        self,
        n0: int,
        n1: int,
        matches: np.ndarray,
        ids0: np.ndarray,
        ids1: np.ndarray,
        visible0: np.ndarray | None,
        visible1: np.ndarray | None,
        seconds: float | None,
        gt0: le.SegmentGT | None = None,
        gt1: le.SegmentGT | None = None,
        scores: np.ndarray | None = None,
    ) -> None:
        """``gt0`` / ``gt1``: the 3D GT of both images' segments, to sort the wrong matches
        by kind (:mod:`plvo_bench.eval.line_errors`); ``seconds`` and ``scores`` as in
        :meth:`add_points`."""
        self.kind = "lines"
        if seconds is not None:
            self.times.append(seconds)
        self.stats.append(mt.line_match_stats(n0, n1, matches, ids0, ids1, visible0, visible1))
        if gt0 is not None and gt1 is not None:
            kinds = le.sort_wrong_matches(matches, ids0, ids1, gt0, gt1)
            self.wrong_kinds = le.add_counts(self.wrong_kinds or {}, kinds)
        m = np.asarray(matches, np.int64).reshape(-1, 2)
        self.visible_gt &= visible0 is not None and visible1 is not None
        sc = np.zeros(len(m)) if scores is None else scores
        hit, n_gt = mt.line_match_hits(m, sc, ids0, ids1, visible0, visible1)
        self._rank(scores, mt.line_match_labels(m, ids0, ids1), hit, n_gt)

    def _rank(self, scores: np.ndarray | None, labels: np.ndarray, hit: np.ndarray, n_gt: int) -> None:
        s = None if scores is None else np.asarray(scores, np.float64).reshape(-1)
        if s is None or len(s) != len(labels) or not np.all(np.isfinite(s)):
            self.unranked = True
            s = np.zeros(len(labels))
        self.ranked.append(cv.RankedMatches(s, labels, hit, n_gt))

    def ranking_summary(self) -> dict:
        """AP, its CI, the recall denominator and the thinned PR curve ('ap' None: why in 'ap_note')."""
        ranked = self.ranked
        if self.kind == "lines":  # a sequence has line contrast for all its frames or none
            den = "GT lines visible in both images" if self.visible_gt else "GT lines seen in both images"
        else:
            den = "GT point pairs (mutual NN of the GT reprojection within the point threshold)"
        if self.unranked:
            return {"ap": None, "ap_ci": None, "ap_recall": den, "ap_note": NO_SCORE, "pr_curve": None}
        ap = cv.average_precision(ranked)
        ci = cv.ap_ci(ranked, seed=CI_SEED, n_boot=CI_BOOT, level=CI_LEVEL)
        out = {"ap": ap, "ap_ci": ci, "ap_recall": den}
        if ap is None:
            out["ap_note"] = "no GT pair in these pairs"
        return {**out, "pr_curve": cv.curve_json(ranked)}

    def pose_summary(self) -> dict:
        """Pose AUC at :data:`plvo_bench.eval.pose_auc.AUC_DEG` with CIs (points only)."""
        if not self.pose_errors:
            note = "no pair with a baseline" if self.pose_skipped else "no pair"
            return {"pose_auc": None, "pose_auc_ci": None, "pose_pairs": 0, "pose_note": note}
        aucs = pa.pose_auc(self.pose_errors)
        ci = pa.pose_auc_ci(self.pose_errors, seed=CI_SEED, n_boot=CI_BOOT, level=CI_LEVEL)
        keys = [f"{t:g}" for t in pa.AUC_DEG]
        return {
            "pose_auc": dict(zip(keys, aucs)),
            "pose_auc_ci": None if ci is None else dict(zip(keys, ci)),
            "pose_pairs": len(self.pose_errors),
            "pose_failed": int(np.sum(~np.isfinite(self.pose_errors))),
        }

    def summary(self) -> dict:
        """One leaderboard.json cell (its keys are read by the markdown, the HTML page and the dashboard)."""
        s = mt.total(self.stats)
        n = len(self.stats)
        return {
            "pairs": n,
            "D": s.detections / n if n else None,
            "M": s.matches,
            "precision": s.precision,
            "recall": s.recall,
            "match_ratio_pct": s.match_ratio_pct,
            "recall_visible": s.recall_visible,
            "time_ms_median": float(np.median(self.times)) * 1e3 if self.times else None,
            "counts": {k: v for k, v in s.to_dict().items() if isinstance(v, int)},
            "precision_ci": ratio_ci([x.correct for x in self.stats], [x.evaluable for x in self.stats]),
            "recall_ci": ratio_ci([x.recalled for x in self.stats], [x.gt_pairs for x in self.stats]),
            **({"wrong_kinds": dict(self.wrong_kinds)} if self.wrong_kinds is not None else {}),
            **self.ranking_summary(),
            **(self.pose_summary() if self.kind == "points" else {}),
        }
