"""Bootstrap confidence intervals over drives (percentile bootstrap, seeded).

A suite gives one number per drive (e.g. ATE RMSE of a method on one sequence); the mean
over drives and its 95 % CI say whether two means differ by more than drive-to-drive
spread. The paired bootstrap resamples *drives*, keeping both methods' numbers of a drive
together, so the spread shared by both (a hard drive is hard for everyone) cancels.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

DEFAULT_BOOT = 10000


@dataclass(frozen=True)
class CI:
    mean: float
    lo: float  # NaN with fewer than 2 drives: one drive has no spread to resample
    hi: float
    n: int
    level: float = 0.95

    @property
    def width(self) -> float:
        return self.hi - self.lo

    def to_dict(self) -> dict:
        return asdict(self)


def _finite(values) -> np.ndarray:
    a = np.asarray(values, dtype=np.float64).ravel()
    return a[np.isfinite(a)]


def _percentile_ci(x: np.ndarray, level: float, n_boot: int, seed: int) -> CI:
    n = len(x)
    if n == 0:
        return CI(float("nan"), float("nan"), float("nan"), 0, level)
    if n == 1:
        return CI(float(x[0]), float("nan"), float("nan"), 1, level)
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, n, size=(n_boot, n))].mean(axis=1)
    alpha = (1.0 - level) / 2.0
    lo, hi = np.quantile(means, [alpha, 1.0 - alpha])
    return CI(float(x.mean()), float(lo), float(hi), n, level)


def bootstrap_ci(values, *, level: float = 0.95, n_boot: int = DEFAULT_BOOT, seed: int = 0) -> CI:
    """Mean of the finite values and its percentile-bootstrap CI (non-finite = failed drive,
    left out; ``n`` says how many drives counted)."""
    return _percentile_ci(_finite(values), level, n_boot, seed)


def paired_bootstrap(a, b, *, level: float = 0.95, n_boot: int = DEFAULT_BOOT, seed: int = 0) -> CI:
    """CI of mean(a - b) over drives where both are finite (a[i], b[i]: the same drive)."""
    a = np.asarray(a, dtype=np.float64).ravel()
    b = np.asarray(b, dtype=np.float64).ravel()
    if a.shape != b.shape:
        raise ValueError(f"paired_bootstrap: {a.shape} vs {b.shape} values (one per drive each)")
    ok = np.isfinite(a) & np.isfinite(b)
    return _percentile_ci(a[ok] - b[ok], level, n_boot, seed)
