"""Scoring of the matcher-only leaderboard (``plvo-bench leaderboard``): frame pairs, the GT of
a pair, per-matcher sums and their bootstrap confidence intervals.

The rules are those of :mod:`plvo_bench.eval.matching` (points: GT reprojection within
``POINT_PX``; lines: GT line ids), so a leaderboard cell and the report's Table II count
alike. Precision and recall come from counts summed over the pairs; their CI resamples
pairs (the unit that is drawn). No I/O here; the harness runs the matchers.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import PlvoError
from . import line_errors as le
from . import matching as mt

CI_LEVEL = 0.95
CI_BOOT = 2000
CI_SEED = 0  # fixed: rerunning the leaderboard gives the same CIs


class LeaderboardError(PlvoError):
    pass


def pair_indices(n_frames: int, gap: int, max_pairs: int | None) -> list[tuple[int, int]]:
    """``(i, i + gap)`` for every i; ``max_pairs`` keeps that many, evenly spread."""
    if gap < 1:
        raise LeaderboardError(f"leaderboard: key 'gap': expected an integer >= 1, got {gap}")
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


@dataclass
class MatcherScores:
    """One matcher on one sequence: the match stats and the matcher's seconds per pair."""

    stats: list[mt.MatchStats] = field(default_factory=list)
    times: list[float] = field(default_factory=list)
    wrong_kinds: dict[str, int] | None = None  # lines with 3D GT: wrong matches by kind

    def add_points(
        self,
        xy0: np.ndarray,
        xy1: np.ndarray,
        matches: np.ndarray,
        gt: tuple[np.ndarray, np.ndarray],
        seconds: float | None,
    ) -> None:
        """``seconds`` None: not timed (an external matches file)."""
        if seconds is not None:
            self.times.append(seconds)
        self.stats.append(mt.point_match_stats(xy0, xy1, matches, *gt))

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
    ) -> None:
        """``gt0`` / ``gt1``: the 3D GT of both images' segments, to sort the wrong matches
        by kind (:mod:`plvo_bench.eval.line_errors`); ``seconds`` None: not timed."""
        if seconds is not None:
            self.times.append(seconds)
        self.stats.append(mt.line_match_stats(n0, n1, matches, ids0, ids1, visible0, visible1))
        if gt0 is not None and gt1 is not None:
            kinds = le.sort_wrong_matches(matches, ids0, ids1, gt0, gt1)
            self.wrong_kinds = le.add_counts(self.wrong_kinds or {}, kinds)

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
        }
