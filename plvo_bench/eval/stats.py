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


def _boot_means(x: np.ndarray, n_boot: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return x[rng.integers(0, len(x), size=(n_boot, len(x)))].mean(axis=1)


def _ci_of(mean: float, means: np.ndarray, n: int, level: float) -> CI:
    alpha = (1.0 - level) / 2.0
    lo, hi = np.quantile(means, [alpha, 1.0 - alpha])
    return CI(mean, float(lo), float(hi), n, level)


def _percentile_ci(x: np.ndarray, level: float, n_boot: int, seed: int) -> CI:
    n = len(x)
    if n == 0:
        return CI(float("nan"), float("nan"), float("nan"), 0, level)
    if n == 1:
        return CI(float(x[0]), float("nan"), float("nan"), 1, level)
    return _ci_of(float(x.mean()), _boot_means(x, n_boot, seed), n, level)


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
    return _ci_of(mean, _nested_means(pairs, n_boot, seed), n, level)


def _nested_means(pairs: list[tuple[np.ndarray, np.ndarray]], n_boot: int, seed: int) -> np.ndarray:
    """(B,) replicate means over drives of the difference of medians: drives resampled, and
    inside each drawn drive each side's reruns."""
    rng = np.random.default_rng(seed)
    drives = rng.integers(0, len(pairs), size=(n_boot, len(pairs)))
    diff = _resampled_medians([x for x, _ in pairs], drives, rng) - _resampled_medians(
        [y for _, y in pairs], drives, rng
    )
    return diff.mean(axis=1)


# ----------------------------------------------------------------------------- p-values

SIGN_FLIP_EXACT_MAX = 16  # drives up to which every sign pattern is enumerated (2^16 = 65536)
SIGN_FLIP_MC = 20000  # random sign patterns beyond that


@dataclass(frozen=True)
class PairedTest:
    """One paired comparison: the bootstrap CI of the mean difference and two p-values of
    "no change" (two-sided), from the same drives."""

    ci: CI
    p_bootstrap: float  # share of bootstrap replicates on the other side of 0 (x2), NaN with < 2 drives
    p_sign_flip: float  # exact / Monte-Carlo randomization test of the sign of each drive's difference
    n: int
    p_bootstrap_raw: float = float("nan")  # the same share without the +1 (0 when no replicate crosses 0)

    @property
    def p(self) -> float:
        """The gate's p-value: the larger of the sign flip's and the raw bootstrap share (both
        must reject). The sign flip is exact whenever a drive's difference is as likely + as -
        under no change, so the larger of the two is a valid p-value whatever the bootstrap
        does; the bootstrap share only adds a guard (for a stochastic method it resamples the
        reruns, so rerun noise keeps p up). Its raw share (no +1) is used so that its
        resolution 2 / (B + 1) never hides a sign-flip p below it (Holm over 300 marks asks
        for 1.7e-4 < 2 / 10001)."""
        return max(self.p_bootstrap_raw, self.p_sign_flip)


def bootstrap_p(replicate_means: np.ndarray, plus_one: bool = True) -> float:
    """Two-sided p-value of "mean difference = 0" from bootstrap replicates of the mean: twice
    the share of replicates on the far side of 0 from the bulk, (count + 1) / (B + 1) so it is
    never 0. Caution: with n drives whose differences all share one sign no replicate crosses
    0, so p = 2 / (B + 1) whatever n is, although under no change all n signs agree with
    probability 2^(1-n) (n = 8: 0.0078); for small n use :func:`sign_flip_p` (or both, as
    :attr:`PairedTest.p`). ``plus_one=False``: the plain share, 0 when no replicate crosses."""
    m = np.asarray(replicate_means, dtype=np.float64)
    if m.size == 0 or not np.all(np.isfinite(m)):
        return float("nan")
    below, above = int(np.sum(m <= 0)), int(np.sum(m >= 0))
    k = int(plus_one)
    return float(min(1.0, 2.0 * (min(below, above) + k) / (m.size + k)))


def sign_flip_p(d, *, n_mc: int = SIGN_FLIP_MC, seed: int = 0) -> float:
    """Two-sided randomization p-value of "no change" for per-drive paired differences ``d``:
    the share of sign patterns s with |sum(s * d)| >= |sum(d)|. Exact (every pattern) up to
    :data:`SIGN_FLIP_EXACT_MAX` drives, else ``n_mc`` seeded random patterns, (count + 1) /
    (n_mc + 1). Valid for any n when a drive's difference is symmetric about 0 under no
    change, which holds when the two sides are exchangeable (a rerun vs its baseline). The
    smallest p it can give is 2^(1-n) (:func:`sign_flip_min_p`). NaN without drives."""
    x = _finite(d)
    n = len(x)
    if n == 0:
        return float("nan")
    obs = abs(float(x.sum()))
    tol = 1e-12 * float(np.abs(x).sum())  # float ties: sum(s * d) computed in another order
    if obs <= tol:
        return 1.0
    if n <= SIGN_FLIP_EXACT_MAX:
        bits = (np.arange(2**n)[:, None] >> np.arange(n)[None, :]) & 1
        sums = np.abs((1 - 2 * bits) @ x)
        return float(np.mean(sums >= obs - tol))
    rng = np.random.default_rng(seed)
    signs = rng.integers(0, 2, size=(n_mc, n)) * 2 - 1
    hits = int(np.sum(np.abs(signs @ x) >= obs - tol))
    return float((hits + 1) / (n_mc + 1))


def sign_flip_min_p(n: int, n_mc: int = SIGN_FLIP_MC) -> float:
    """The smallest p-value :func:`sign_flip_p` can return with ``n`` drives: a comparison
    with fewer drives than log2(2 / alpha) can never reject at level alpha."""
    if n <= 0:
        return float("nan")
    exact = 2.0 ** (1 - n)
    return exact if n <= SIGN_FLIP_EXACT_MAX else max(exact, 1.0 / (n_mc + 1))


def paired_test(a, b, *, level: float = 0.95, n_boot: int = DEFAULT_BOOT, seed: int = 0) -> PairedTest:
    """:func:`paired_bootstrap`'s CI (same replicates, same numbers) plus both p-values of
    mean(a - b) = 0 over the drives where both are finite."""
    a = np.asarray(a, dtype=np.float64).ravel()
    b = np.asarray(b, dtype=np.float64).ravel()
    if a.shape != b.shape:
        raise ValueError(f"paired_test: {a.shape} vs {b.shape} values (one per drive each)")
    ok = np.isfinite(a) & np.isfinite(b)
    d = a[ok] - b[ok]
    n = len(d)
    if n < 2:
        return PairedTest(_percentile_ci(d, level, n_boot, seed), float("nan"), sign_flip_p(d, seed=seed), n)
    means = _boot_means(d, n_boot, seed)
    return _test(_ci_of(float(d.mean()), means, n, level), means, d, seed)


def _test(ci: CI, means: np.ndarray, d: np.ndarray, seed: int) -> PairedTest:
    return PairedTest(ci, bootstrap_p(means), sign_flip_p(d, seed=seed), len(d), bootstrap_p(means, plus_one=False))


def paired_test_nested(
    a: list, b: list, *, level: float = 0.95, n_boot: int = DEFAULT_BOOT, seed: int = 0
) -> PairedTest:
    """:func:`paired_bootstrap_nested`'s CI (same replicates) plus the bootstrap p-value from
    those replicates and the sign-flip p-value of the per-drive differences of medians."""
    if len(a) != len(b):
        raise ValueError(f"paired_test_nested: {len(a)} vs {len(b)} drives")
    pairs = [(_finite(x), _finite(y)) for x, y in zip(a, b)]
    pairs = [(x, y) for x, y in pairs if len(x) and len(y)]
    d = np.array([np.median(x) - np.median(y) for x, y in pairs])
    n = len(pairs)
    if n < 2:
        ci = paired_bootstrap_nested(a, b, level=level, n_boot=n_boot, seed=seed)
        return PairedTest(ci, float("nan"), sign_flip_p(d, seed=seed), n)
    means = _nested_means(pairs, n_boot, seed)
    return _test(_ci_of(float(d.mean()), means, n, level), means, d, seed)


# ----------------------------------------------------------------------------- multiplicity

MULTIPLICITY = ("holm", "bh", "none")


def adjust_p(p, method: str = "holm") -> np.ndarray:
    """Multiplicity-adjusted p-values (same order; NaN stays NaN and is not counted in m).

    ``holm``: Holm's step-down Bonferroni, p_(i) -> max_{j <= i} min(1, (m - j + 1) p_(j));
    rejecting adjusted p <= alpha keeps the chance of *any* false rejection (family-wise
    error) <= alpha under any dependence between the tests. ``bh``: Benjamini-Hochberg,
    p_(i) -> min_{j >= i} min(1, m p_(j) / j); controls the expected share of false
    rejections (FDR), which equals the family-wise error only when every null holds, and
    only under positive dependence. ``none``: unchanged."""
    if method not in MULTIPLICITY:
        raise ValueError(f"adjust_p: method {method!r}, expected one of {MULTIPLICITY}")
    p = np.asarray(p, dtype=np.float64).ravel()
    out = np.full(p.shape, np.nan)
    ok = np.where(np.isfinite(p))[0]
    m = len(ok)
    if m == 0 or method == "none":
        out[ok] = p[ok]
        return out
    order = ok[np.argsort(p[ok], kind="stable")]
    ps = p[order]
    rank = np.arange(1, m + 1)
    if method == "holm":
        adj = np.maximum.accumulate(np.minimum(1.0, (m - rank + 1) * ps))
    else:
        adj = np.minimum.accumulate(np.minimum(1.0, m * ps / rank)[::-1])[::-1]
    out[order] = adj
    return out
