"""Tracking-aware order of runs: a run that lost track never ranks ahead of one that did not.

ATE counts a lost frame (its pose is the constant-velocity prediction, see
:mod:`plvo_bench.eval.trajectory`), but a run that loses track in a hard stretch and
coasts through it can still end with a lower ATE than one that tracked every frame
through it (measured: a 40-frame fog drive, ``orb+lsd-lbd/both`` 85 % tracked, ATE 0.315 m
vs ``method2/both`` 100 %, 0.494 m). So every ranking here is lexicographic: first the
tracked share (higher first), then the error (lower first); a failed run (no finite
error) comes last. Reports put the tracked share next to every ATE they show.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from typing import TypeVar

T = TypeVar("T")


def _num(v: object) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def tracking_aware_key(error: float | None, tracked_pct: float | None) -> tuple[int, float, float]:
    """Sort key (ascending = better) of one run: failed runs last, then by tracked share
    (higher first), then by error (lower first)."""
    e, t = _num(error), _num(tracked_pct)
    if e is None:
        return (1, math.inf, math.inf)
    return (0, -(t if t is not None else 0.0), e)


def better(a: tuple[float | None, float | None], b: tuple[float | None, float | None]) -> bool:
    """Whether run ``a`` = (error, tracked %) ranks strictly ahead of run ``b`` on the same drive."""
    return tracking_aware_key(*a) < tracking_aware_key(*b)


def rank(items: Iterable[T], error: Callable[[T], float | None], tracked: Callable[[T], float | None]) -> list[T]:
    """``items`` best first under :func:`tracking_aware_key` (stable for ties)."""
    return sorted(items, key=lambda it: tracking_aware_key(error(it), tracked(it)))
