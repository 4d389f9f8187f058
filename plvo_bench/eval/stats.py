"""Bootstrap confidence intervals over drives (percentile bootstrap, seeded).

A suite gives one number per drive (e.g. ATE RMSE of a method on one sequence); the mean
over drives and its 95 % CI say whether two means differ by more than drive-to-drive
spread. The paired bootstrap resamples *drives*, keeping both methods' numbers of a drive
together, so the spread shared by both (a hard drive is hard for everyone) cancels. A stochastic
method (several reruns per drive, compared on medians) also resamples its reruns inside
each drive (:func:`paired_bootstrap_nested`), so run-to-run noise widens the CI instead of
passing for a change.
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


def _resampled_medians(reps: list[np.ndarray], drives: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(B, n) medians of each drawn drive's reruns, each resampled with replacement (as many
    draws as the drive has reruns)."""
    k = np.array([len(r) for r in reps])
    pad = np.full((len(reps), int(k.max())), np.nan)
    for i, r in enumerate(reps):
        pad[i, : len(r)] = r
    kd = k[drives]  # (B, n) reruns of each drawn drive
    pick = np.floor(rng.random((*drives.shape, pad.shape[1])) * kd[..., None]).astype(np.int64)
    vals = pad[drives[..., None], pick]
    vals[np.arange(pad.shape[1]) >= kd[..., None]] = np.nan  # a drive with fewer reruns draws fewer
    return np.nanmedian(vals, axis=2)


def paired_bootstrap_nested(a: list, b: list, *, level: float = 0.95, n_boot: int = DEFAULT_BOOT, seed: int = 0) -> CI:
    """CI of mean over drives of (median(a[i]) - median(b[i])), a[i] / b[i] the reruns of drive
    i on each side (their finite values; a drive with none on either side is left out). Each
    replicate resamples the drives and, inside every drawn drive, each side's reruns: the
    two-stage bootstrap of nested data, so a difference of medians that the reruns' own
    spread explains does not exclude 0."""
    if len(a) != len(b):
        raise ValueError(f"paired_bootstrap_nested: {len(a)} vs {len(b)} drives")
    pairs = [(_finite(x), _finite(y)) for x, y in zip(a, b)]
    pairs = [(x, y) for x, y in pairs if len(x) and len(y)]
    n = len(pairs)
    if n == 0:
        return CI(float("nan"), float("nan"), float("nan"), 0, level)
    mean = float(np.mean([np.median(x) - np.median(y) for x, y in pairs]))
    if n == 1:
        return CI(mean, float("nan"), float("nan"), 1, level)
    rng = np.random.default_rng(seed)
    drives = rng.integers(0, n, size=(n_boot, n))
    diff = _resampled_medians([x for x, _ in pairs], drives, rng) - _resampled_medians(
        [y for _, y in pairs], drives, rng
    )
    alpha = (1.0 - level) / 2.0
    lo, hi = np.quantile(diff.mean(axis=1), [alpha, 1.0 - alpha])
    return CI(mean, float(lo), float(hi), n, level)
