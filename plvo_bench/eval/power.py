"""Power of the nightly gate from null reruns: false-alarm rate and minimum detectable effect.

Input per (method, condition, metric): a null matrix ``null[d, k]``, the metric on drive d
in rerun k, every rerun made with a perturbation that does not change what the method is
(another RANSAC seed, other render / sensor-noise seeds; ``plvo-bench gate null``). The
gate compares one run with one baseline on the same drives, so a null comparison is two
distinct reruns per drive; a regression of relative size e multiplies the current side by
(1 + e) (or 1 - e for a higher-is-better metric).

The rule is the gate's own (:func:`plvo_bench.eval.gate.judge`): past the threshold AND a
p-value <= the per-mark level. With Holm (or BH) over ``m`` marks one real regression is
flagged when its p <= alpha / m (the first step of both procedures; later marks get looser
levels only when several marks moved), so :func:`mark_alpha` uses alpha / m: the MDE here
is that of a regression that moves one mark of the record.

Two estimates of the minimum detectable effect (MDE: the smallest relative change flagged
with probability >= ``power``, default 0.9):

* :func:`mde_simulated`: the flag rate of injected effects on resampled null pairs (seeded),
  interpolated on a grid of effects;
* :func:`mde_analytic`: the normal approximation from the null variance. The paired mean
  difference over n drives has standard error ``se = sqrt(2 sum_d var_d) / n`` (var_d: the
  rerun variance of drive d; both sides are independent reruns), relative to the mean
  ``s = se / mean``. The test needs ``e >= (z(1 - a/2) + z(power)) s`` and the threshold
  ``e >= threshold + z(power) s``; the MDE is the larger. It is infinite when the gate's
  test cannot reach ``a`` with n drives (sign flip: 2^(1-n) > a): no effect is ever flagged.

Neither models a change that hits drives unevenly (real changes do: that spread is what the
seeded-effect trials measure, :func:`calibrate_effect`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from scipy.stats import norm

from ..errors import PlvoError
from .gate import Gate, GateMeta, MetricRule, cells, judge, min_p, raw_flags
from .stats import bootstrap_ci

DEFAULT_EFFECTS = (0.0, 0.02, 0.05, 0.075, 0.10, 0.15, 0.20, 0.30, 0.50)
DEFAULT_TRIALS = 200
DEFAULT_POWER = 0.9
POWER_BOOT = 1000  # bootstrap resamples per simulated mark (the gate's p is the sign flip's unless they cross 0)


class PowerError(PlvoError):
    pass


def check_null(null: np.ndarray) -> np.ndarray:
    """A (drives, reruns) matrix of finite values, >= 2 reruns and >= 2 drives."""
    x = np.asarray(null, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] < 2 or x.shape[1] < 2:
        raise PowerError(f"null reruns: expected a (drives >= 2, reruns >= 2) matrix, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise PowerError("null reruns: every value must be finite (drop failed reruns first)")
    return x


def mark_alpha(alpha: float, family_size: int) -> float:
    """The level one mark is tested at when it is the only true regression among
    ``family_size`` marks under Holm or BH: alpha / m."""
    if family_size < 1:
        raise PowerError(f"family_size: expected >= 1 marks, got {family_size}")
    return alpha / family_size


def _pair(x: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Two distinct reruns per drive: (baseline side, current side)."""
    n, k = x.shape
    a = rng.integers(0, k, n)
    b = (a + rng.integers(1, k, n)) % k  # another rerun than a
    rows = np.arange(n)
    return x[rows, a], x[rows, b]


def _scale(rule: MetricRule, effect: float) -> float:
    """Factor a regression of relative size ``effect`` multiplies the metric by."""
    return 1.0 + effect if rule.direction == "lower" else 1.0 - effect


def flag_rate(
    null: np.ndarray,
    rule: MetricRule,
    meta: GateMeta,
    effect: float,
    *,
    trials: int = DEFAULT_TRIALS,
    seed: int = 0,
    marks: tuple[str, ...] = ("regressed",),
) -> float:
    """Share of ``trials`` simulated comparisons whose mark is in ``marks`` when the current
    side carries a regression of ``effect`` (0: the null). ``meta.alpha`` is the per-mark level."""
    x = check_null(null)
    rng = np.random.default_rng(seed)
    hits = 0
    for t in range(trials):
        base, cur = _pair(x, rng)
        mark, *_ = judge(rule, base, cur * _scale(rule, effect), meta, seed=seed + t)
        hits += mark in marks
    return hits / trials


def false_alarm_rate(null: np.ndarray, rule: MetricRule, meta: GateMeta, **kw) -> float:
    """Share of null comparisons flagged either way (regressed or improved)."""
    return flag_rate(null, rule, meta, 0.0, marks=("regressed", "improved"), **kw)


def power_curve(
    null: np.ndarray, rule: MetricRule, meta: GateMeta, effects=DEFAULT_EFFECTS, **kw
) -> list[tuple[float, float]]:
    """(effect, share of trials flagged 'regressed') over ``effects``."""
    return [(float(e), flag_rate(null, rule, meta, float(e), **kw)) for e in effects]


def mde_from_curve(curve: list[tuple[float, float]], power: float = DEFAULT_POWER) -> float:
    """The smallest effect with flag rate >= ``power``, linearly interpolated between the
    grid points around it; inf when no effect of the grid reaches it."""
    pts = sorted(curve)
    for i, (e, r) in enumerate(pts):
        if r >= power:
            if i == 0:
                return e
            e0, r0 = pts[i - 1]
            return e0 + (e - e0) * (power - r0) / (r - r0) if r > r0 else e
    return math.inf


def mde_simulated(
    null: np.ndarray, rule: MetricRule, meta: GateMeta, effects=DEFAULT_EFFECTS, power: float = DEFAULT_POWER, **kw
) -> float:
    """:func:`mde_from_curve` of the simulated :func:`power_curve`."""
    return mde_from_curve(power_curve(null, rule, meta, effects, **kw), power)


def relative_se(null: np.ndarray) -> float:
    """Standard error of the paired mean difference of two independent reruns, relative to
    the mean over drives: sqrt(2 sum_d var_d) / n / mean."""
    x = check_null(null)
    n = x.shape[0]
    mean = float(np.mean(x))
    if mean == 0:
        return math.inf
    return float(math.sqrt(2.0 * np.sum(np.var(x, axis=1, ddof=1))) / n / abs(mean))


def mde_analytic(null: np.ndarray, rule: MetricRule, meta: GateMeta, power: float = DEFAULT_POWER) -> float:
    """The normal-approximation MDE of the module doc (relative rules only)."""
    if not rule.relative:
        raise PowerError(f"rule {rule.pattern!r}: the analytic MDE is for relative thresholds")
    x = check_null(null)
    if min_p(x.shape[0], meta) > meta.alpha:
        return math.inf
    s = relative_se(x)
    zp, za = float(norm.ppf(power)), float(norm.ppf(1.0 - meta.alpha / 2.0))
    return max((za + zp) * s, rule.threshold + zp * s)


DESIGN_TARGETS = (0.05, 0.10, 0.20)  # relative effects the suite design is sized for
MAX_DESIGN_DRIVES = 10_000


def drives_needed(
    null: np.ndarray, rule: MetricRule, meta: GateMeta, target: float, power: float = DEFAULT_POWER
) -> int | None:
    """The fewest drives per cell for which :func:`mde_analytic` is <= ``target``, if the
    drives were like these (their mean rerun variance and mean level): what sizes a suite.
    The relative standard error falls as 1/sqrt(n): ``s(n) = sqrt(2 v) / sqrt(n) / mean``
    (v: the mean over drives of the rerun variance), and n must also let the test reach
    ``meta.alpha`` (the sign flip: 2^(1-n) <= alpha). None when no n reaches the target:
    the threshold alone is above it (``threshold + z(power) s >= target`` for every s > 0)."""
    if not rule.relative:
        raise PowerError(f"rule {rule.pattern!r}: drives_needed is for relative thresholds")
    x = check_null(null)
    mean = abs(float(np.mean(x)))
    if mean == 0 or rule.threshold >= target:
        return None
    v = float(np.mean(np.var(x, axis=1, ddof=1)))
    zp, za = float(norm.ppf(power)), float(norm.ppf(1.0 - meta.alpha / 2.0))
    # the larger of the test term (za + zp) s and the threshold term t + zp s must be <= target
    s_max = min(target / (za + zp), (target - rule.threshold) / zp)
    n = max(2, math.ceil(2.0 * v / (s_max * mean) ** 2)) if v > 0 else 2
    while min_p(n, meta) > meta.alpha:
        n += 1
    return n if n <= MAX_DESIGN_DRIVES else None


@dataclass(frozen=True)
class MetricPower:
    """One metric's power: what ``results/gate_power_*.json`` records per metric and condition."""

    metric: str
    n_drives: int
    n_reruns: int
    threshold: float
    mark_alpha: float
    relative_se: float
    false_alarm_rate: float  # at mark_alpha, either direction
    curve: list[tuple[float, float]]
    mde_simulated: float
    mde_analytic: float
    trials: int
    seed: int
    drives_for_mde: dict[str, int | None] = dataclasses.field(default_factory=dict)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        for k in ("mde_simulated", "mde_analytic", "relative_se"):
            d[k] = None if not math.isfinite(d[k]) else d[k]  # JSON has no inf
        d["curve"] = [list(p) for p in self.curve]
        return d


def metric_power(
    metric: str,
    null: np.ndarray,
    rule: MetricRule,
    meta: GateMeta,
    *,
    family_size: int,
    effects=DEFAULT_EFFECTS,
    trials: int = DEFAULT_TRIALS,
    seed: int = 0,
    power: float = DEFAULT_POWER,
) -> MetricPower:
    """False-alarm rate, power curve and both MDEs of one metric under the gate's rule with
    ``family_size`` marks in the record (``meta.alpha``: the record-level rate)."""
    x = check_null(null)
    a = mark_alpha(meta.alpha, family_size)
    m = dataclasses.replace(meta, alpha=a, n_boot=min(meta.n_boot, POWER_BOOT))
    curve = power_curve(x, rule, m, effects, trials=trials, seed=seed)
    return MetricPower(
        metric=metric,
        n_drives=int(x.shape[0]),
        n_reruns=int(x.shape[1]),
        threshold=rule.threshold,
        mark_alpha=a,
        relative_se=relative_se(x),
        false_alarm_rate=false_alarm_rate(x, rule, m, trials=trials, seed=seed + 1),
        curve=curve,
        mde_simulated=mde_from_curve(curve, power),
        mde_analytic=mde_analytic(x, rule, m, power),
        trials=trials,
        seed=seed,
        drives_for_mde={f"{t:g}": drives_needed(x, rule, m, t, power) for t in DESIGN_TARGETS},
    )


def best_metric(results: list[MetricPower]) -> MetricPower:
    """The metric with the smallest simulated MDE (then analytic): the gate's headline candidate."""
    if not results:
        raise PowerError("best_metric: no metrics")
    return min(results, key=lambda r: (r.mde_simulated, r.mde_analytic, r.metric))


# ----------------------------------------------------------------------------- seeded effects


def calibrate_effect(base: np.ndarray, seeded: np.ndarray, *, seed: int = 0) -> dict:
    """The relative change a seeded effect causes on one metric, from calibration runs kept
    apart from the detection trials: mean over drives of seeded / base - 1, with its bootstrap
    CI over drives, and the ratio of the means (what the gate's relative threshold sees)."""
    b, s = np.asarray(base, np.float64).ravel(), np.asarray(seeded, np.float64).ravel()
    if b.shape != s.shape or b.size < 1:
        raise PowerError(f"calibrate_effect: {b.shape} vs {s.shape} values (one per drive each)")
    ok = np.isfinite(b) & np.isfinite(s) & (b != 0)
    rel = s[ok] / b[ok] - 1.0
    ci = bootstrap_ci(rel, seed=seed)
    return {
        "n_drives": int(ok.sum()),
        "relative_change": ci.mean,
        "ci": [ci.lo, ci.hi],
        "ratio_of_means": float(s[ok].mean() / b[ok].mean() - 1.0) if ok.any() else None,
    }


def detection_rate(marks: list[str], flagged: tuple[str, ...] = ("regressed",)) -> float:
    """Share of detection trials whose headline mark was flagged."""
    if not marks:
        raise PowerError("detection_rate: no trials")
    return sum(m in flagged for m in marks) / len(marks)


# ----------------------------------------------------------------------------- from null records


def null_matrix(
    records: list[dict], method: str, condition: str, metric: str, *, same_renders: bool = True
) -> tuple[list[str], np.ndarray]:
    """(drives, matrix drives x reruns) of ``metric`` over null rerun records (nightly records of
    one unchanged method, each made with other seeds): the drives that every record has with a
    finite value, on the same dataset key."""
    return _matrix([cells(r) for r in records], method, condition, metric, same_renders)


def _matrix(
    per: list[dict], method: str, condition: str, metric: str, same_renders: bool = True
) -> tuple[list[str], np.ndarray]:
    """``same_renders`` False: a render null (the records' drives rendered with other noise
    seeds, so their dataset keys differ): drives are paired by name alone."""
    found = [c.get((method, condition)) for c in per]
    cs = [c for c in found if c is not None]
    if len(cs) < len(found) or len(cs) < 2:
        return [], np.zeros((0, len(found)))
    first = cs[0]
    drives = [
        d
        for d in sorted(first.keys)
        if all(
            (not same_renders or c.keys.get(d) == first.keys[d]) and d in c.keys and metric in c.values.get(d, {})
            for c in cs
        )
    ]
    return drives, np.array([[c.values[d][metric] for c in cs] for d in drives], dtype=np.float64).reshape(
        len(drives), len(cs)
    )


def null_summary(records: list[dict], *, same_renders: bool = True) -> list[dict]:
    """Per (method, condition, metric) of the null reruns: how far a harmless change moves it.
    ``relative_se``: the paired mean difference's standard error relative to the mean (what a
    gate comparing two such runs sees); ``drive_cv_median``: the median over drives of the
    reruns' coefficient of variation; ``max_rel_move``: the largest |value / drive mean - 1|."""
    per = [cells(r) for r in records]
    out = []
    for method, cond in sorted({k for c in per for k in c}):
        names = {n for c in per if (method, cond) in c for v in c[(method, cond)].values.values() for n in v}
        for metric in sorted(names):
            drives, x = _matrix(per, method, cond, metric, same_renders)
            if len(drives) < 2:
                continue
            mean_d = x.mean(axis=1)
            with np.errstate(divide="ignore", invalid="ignore"):
                cv = np.where(mean_d != 0, x.std(axis=1, ddof=1) / np.abs(mean_d), np.nan)
                move = np.where(mean_d[:, None] != 0, np.abs(x / mean_d[:, None] - 1.0), np.nan)
            out.append(
                {
                    "method": method,
                    "condition": cond,
                    "metric": metric,
                    "n_drives": len(drives),
                    "n_reruns": int(x.shape[1]),
                    "mean": float(x.mean()),
                    "relative_se": _finite_or_none(relative_se(x)),
                    "drive_cv_median": _finite_or_none(float(np.nanmedian(cv))) if np.isfinite(cv).any() else None,
                    "max_rel_move": _finite_or_none(float(np.nanmax(move))) if np.isfinite(move).any() else None,
                }
            )
    return out


def _finite_or_none(v: float) -> float | None:
    return v if math.isfinite(v) else None


def _without_renders(record: dict) -> dict:
    """The record with its runs' dataset keys and render checksums dropped (a render null
    compares other renders of the same drives on purpose)."""
    runs = [{**{k: v for k, v in r.items() if k != "renders"}, "key": ""} for r in record.get("runs") or []]
    return {**record, "runs": runs}


def family_size(records: list[dict], gate: Gate) -> int:
    """Marks with a p-value that one comparison of two of these records yields: the ``m`` of
    the gate's multiplicity adjustment."""
    if len(records) < 2:
        raise PowerError("family_size: needs two records")
    return max(1, sum(isinstance(f.get("p_value"), float) for f in raw_flags(records[1], records[0], gate)))


def gate_power(
    records: list[dict],
    gate: Gate,
    *,
    effects=DEFAULT_EFFECTS,
    trials: int = DEFAULT_TRIALS,
    seed: int = 0,
    power: float = DEFAULT_POWER,
    metrics: tuple[str, ...] | None = None,
    same_renders: bool = True,
) -> list[dict]:
    """:func:`metric_power` of every (method, condition, gated relative metric) of the null
    rerun ``records`` under ``gate``, at the family size of one comparison of them.
    ``same_renders`` False: render nulls (:func:`null_matrix`); the family is counted as if
    the renders were the same (the gate would call every mark of other renders not comparable)."""
    fam = records if same_renders else [_without_renders(r) for r in records]
    m = family_size(fam, gate)
    out = []
    for row in null_summary(records, same_renders=same_renders):
        rule = gate.rule(row["method"], row["metric"])
        if rule is None or not rule.relative or (metrics and row["metric"] not in metrics):
            continue
        _, x = null_matrix(records, row["method"], row["condition"], row["metric"], same_renders=same_renders)
        res = metric_power(
            row["metric"], x, rule, gate.meta, family_size=m, effects=effects, trials=trials, seed=seed, power=power
        )
        out.append({"method": row["method"], "condition": row["condition"], "family_size": m, **res.to_dict()})
    return out
