"""The nightly regression gate: rules as data, a record compared with an accepted baseline.

Rules live in a TOML file (``suites/gate.toml``)::

    [gate]
    reference = "orb+lsd-lbd/points"  # speed ratios: method / reference on the same drive, same run
    stochastic = []                   # extra 'method/mode' globs rerun `repeats` times (+ methods marked stochastic)
    repeats = 3                       # ... and compared on the median over the reruns
    level = 0.95                      # paired bootstrap CI of the difference over drives
    n_boot = 10000
    min_drives = 2                    # fewer paired drives: 'not comparable'
    min_timed_s = 1.0                 # speed metrics only from drives whose VO took this many CPU s

    [[metrics]]                       # first rule whose globs match a metric decides
    pattern = "ate_rmse_m"            # glob on the metric name
    method = "*"                      # glob on 'method/mode' (default: every method)
    direction = "lower"               # lower | higher is better
    threshold = 0.10                  # the change that matters ...
    relative = true                   # ... as a share of the baseline mean (false: in metric units)
    same_machine = false              # true: compared only with a baseline from this machine

A change is flagged only when |mean difference| exceeds the threshold **and** the paired
bootstrap CI of (record - baseline) over the drives both have (same dataset key) excludes 0:
one noisy drive cannot raise an alarm, and a tiny-but-consistent change is not one either.
For a stochastic method the record keeps every rerun, and the CI resamples the reruns inside
each drive as well (``ci_over = "drives x reruns"`` in the flag): with the drives alone, the
median of 3 ORB-SLAM3 reruns moved enough between unchanged nightlies to flag RPE once in 3.
Marks: ``regressed`` / ``improved`` / ``ok`` per metric; ``new failure`` / ``fixed`` for
runs that fail (an error or no finite ATE) on a drive where the other side did not;
``not comparable`` where the baseline lacks the metric or the drives, or the machine differs
for a ``same_machine`` rule. Metrics no rule matches are recorded, not gated.
"""

from __future__ import annotations

import fnmatch
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ScenarioError
from ..scenario import from_table, read_toml
from ..vo.methods import is_stochastic
from .stats import paired_bootstrap, paired_bootstrap_nested

ALL_CONDITIONS = "all"  # the pooled comparison over every (condition, drive) pair
DIRECTIONS = ("lower", "higher")
GATING_MARKS = ("regressed", "new failure")  # marks that fail the gate (exit code, JUnit failure)
STATUS_METRIC = "status"


@dataclass
class GateMeta:
    reference: str = "orb+lsd-lbd/points"
    # extra 'method/mode' globs to rerun; methods whose data entry says stochastic = true
    # (plvo_bench/methods/peers.toml: ORB-SLAM3) are rerun without being named here
    stochastic: list[str] = field(default_factory=list)
    repeats: int = 3
    level: float = 0.95
    n_boot: int = 10000
    min_drives: int = 2
    min_timed_s: float = 1.0


@dataclass
class MetricRule:
    pattern: str = ""
    method: str = "*"
    direction: str = "lower"
    threshold: float = 0.0
    relative: bool = True
    same_machine: bool = False

    def matches(self, method: str, metric: str) -> bool:
        return fnmatch.fnmatchcase(metric, self.pattern) and fnmatch.fnmatchcase(method, self.method)


@dataclass
class Gate:
    path: Path
    meta: GateMeta
    rules: list[MetricRule]

    def rule(self, method: str, metric: str) -> MetricRule | None:
        return next((r for r in self.rules if r.matches(method, metric)), None)

    def is_stochastic(self, method: str, marked: bool | None = None) -> bool:
        """``method`` is a 'name/mode' label of a suite run; ``marked``: whether its method
        entry says ``stochastic`` (None: look the name up in the registry)."""
        if marked is None:
            marked = is_stochastic(method.split("/", 1)[0])
        return marked or any(fnmatch.fnmatchcase(method, p) for p in self.meta.stochastic)

    def repeats_for(self, method: str, marked: bool | None = None) -> int:
        return self.meta.repeats if self.is_stochastic(method, marked) else 1


def _check_meta(m: GateMeta, file: str) -> None:
    if not 1 <= m.repeats <= 100:
        raise ScenarioError(file, "gate.repeats", "an integer in [1, 100]", m.repeats)
    if not 0.5 <= m.level < 1.0:
        raise ScenarioError(file, "gate.level", "a confidence level in [0.5, 1)", m.level)
    if not 100 <= m.n_boot <= 1_000_000:
        raise ScenarioError(file, "gate.n_boot", "an integer in [100, 1e6] resamples", m.n_boot)
    if not 2 <= m.min_drives <= 10000:
        raise ScenarioError(file, "gate.min_drives", "an integer >= 2 (one drive has no spread)", m.min_drives)
    if not 0.0 <= m.min_timed_s <= 3600.0:
        raise ScenarioError(file, "gate.min_timed_s", "CPU seconds in [0, 3600]", m.min_timed_s)
    if "/" not in m.reference:
        raise ScenarioError(file, "gate.reference", "a 'method/mode' label, e.g. orb+lsd-lbd/points", m.reference)


def _check_rule(r: MetricRule, file: str, where: str) -> None:
    if not r.pattern:
        raise ScenarioError(file, f"{where}.pattern", "a glob on metric names, e.g. 'rpe_*'")
    if r.direction not in DIRECTIONS:
        raise ScenarioError(file, f"{where}.direction", " | ".join(DIRECTIONS), r.direction)
    if not (math.isfinite(r.threshold) and 0 <= r.threshold <= 1e6):
        raise ScenarioError(file, f"{where}.threshold", "a number in [0, 1e6]", r.threshold)


def load_gate(path: str | Path) -> Gate:
    """Read and validate a gate file; every error names the file, the key and what was expected."""
    path = Path(path)
    file = str(path)
    data = read_toml(path, "gate", {"gate", "metrics"})
    meta = from_table(GateMeta, data.get("gate", {}), file, "gate")
    _check_meta(meta, file)
    tables = data.get("metrics", [])
    if not isinstance(tables, list) or not tables:
        raise ScenarioError(file, "metrics", "at least one [[metrics]] table", tables)
    rules = []
    for i, t in enumerate(tables):
        rule = from_table(MetricRule, t, file, f"metrics[{i}]")
        _check_rule(rule, file, f"metrics[{i}]")
        rules.append(rule)
    return Gate(path, meta, rules)


# ----------------------------------------------------------------------------- record tables


def run_failed(run: dict) -> bool:
    """An error, or a run with no finite ATE (lost from the start): a failed drive."""
    ate = (run.get("metrics") or {}).get("ate_rmse_m")
    return not run.get("ok") or not isinstance(ate, (int, float)) or not math.isfinite(ate)


@dataclass
class Cell:
    """One (method, condition) of a record: per-drive metrics, dataset keys, failed drives."""

    values: dict[str, dict[str, float]] = field(default_factory=dict)  # drive -> metric -> value
    keys: dict[str, str] = field(default_factory=dict)  # drive -> dataset key
    failed: set[str] = field(default_factory=set)
    # drive -> metric -> the finite values of its reruns (stochastic peers; values holds the median)
    repeats: dict[str, dict[str, list[float]]] = field(default_factory=dict)


def cells(record: dict) -> dict[tuple[str, str], Cell]:
    """(method, condition) -> Cell, plus (method, 'all') pooling every condition's drives."""
    out: dict[tuple[str, str], Cell] = {}
    for r in record.get("runs", []):
        for cond, drive in ((r["condition"], r["sequence"]), (ALL_CONDITIONS, f"{r['condition']}/{r['sequence']}")):
            c = out.setdefault((r["method"], cond), Cell())
            c.keys[drive] = r.get("key", "")
            if run_failed(r):
                c.failed.add(drive)
            else:
                c.values[drive] = {k: v for k, v in (r.get("metrics") or {}).items() if _finite(v)}
                if r.get("repeat_metrics"):
                    c.repeats[drive] = _repeat_values(r["repeat_metrics"])
    return out


def _repeat_values(repeat_metrics: list) -> dict[str, list[float]]:
    """metric -> the finite values of the reruns that have it (a failed rerun has none)."""
    out: dict[str, list[float]] = {}
    for m in repeat_metrics:
        for k, v in (m or {}).items():
            if _finite(v):
                out.setdefault(k, []).append(float(v))
    return out


def _finite(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def aggregate(record: dict) -> list[dict]:
    """Mean over the finished drives of every metric per (method, condition)."""
    rows = []
    for (method, cond), c in sorted(cells(record).items()):
        names = sorted({k for v in c.values.values() for k in v})
        metrics = {n: float(np.mean([v[n] for v in c.values.values() if n in v])) for n in names}
        rows.append(
            {"method": method, "condition": cond, "metrics": metrics, "drives": len(c.keys), "failed": len(c.failed)}
        )
    return rows


# ----------------------------------------------------------------------------- comparison


def _flag(
    method: str,
    cond: str,
    metric: str,
    mark: str,
    base: float | None = None,
    value: float | None = None,
    ci=None,
    **extra,
) -> dict:
    delta = value - base if base is not None and value is not None else None
    return {
        "method": method,
        "condition": cond,
        "metric": metric,
        "mark": mark,
        "baseline_value": base,
        "value": value,
        "delta": delta,
        "ci_low": ci.lo if ci is not None else None,
        "ci_high": ci.hi if ci is not None else None,
        **extra,
    }


def _same_drives(cur: Cell, base: Cell) -> list[str]:
    """Drives both sides ran on the same data (a changed dataset key is another drive)."""
    return sorted(d for d in cur.keys if d in base.keys and cur.keys[d] == base.keys[d])


def _status_flags(method: str, cond: str, cur: Cell, base: Cell, drives: list[str]) -> list[dict]:
    new = [d for d in drives if d in cur.failed and d not in base.failed]
    fixed = [d for d in drives if d in base.failed and d not in cur.failed]
    if new:
        return [_flag(method, cond, STATUS_METRIC, "new failure", len(fixed), len(new), drives=new)]
    if fixed:
        return [_flag(method, cond, STATUS_METRIC, "fixed", float(len(fixed)), 0.0, drives=fixed)]
    return [
        _flag(
            method,
            cond,
            STATUS_METRIC,
            "ok",
            float(len(base.failed & set(drives))),
            float(len(cur.failed & set(drives))),
        )
    ]


def judge(
    rule: MetricRule,
    base: np.ndarray,
    cur: np.ndarray,
    meta: GateMeta,
    seed: int = 0,
    reruns: tuple[list, list] | None = None,
):
    """(mark, baseline mean, mean, CI of the mean difference) of paired per-drive values.
    ``reruns`` (current, baseline): per drive the values of a stochastic method's reruns,
    whose medians ``cur`` / ``base`` are; the CI then resamples them too (nested bootstrap)."""
    if reruns is not None:
        ci = paired_bootstrap_nested(reruns[0], reruns[1], level=meta.level, n_boot=meta.n_boot, seed=seed)
    else:
        ci = paired_bootstrap(cur, base, level=meta.level, n_boot=meta.n_boot, seed=seed)
    b, v = float(base.mean()), float(cur.mean())
    return decide(rule, b, v, ci.lo, ci.hi), b, v, ci


def _reruns(cur: Cell, base: Cell, drives: list[str], metric: str) -> tuple[list, list] | None:
    """Both sides' rerun values per drive when every drive has several on both sides, else
    None (a deterministic method, or a baseline recorded before reruns were kept)."""
    c = [cur.repeats.get(d, {}).get(metric, []) for d in drives]
    b = [base.repeats.get(d, {}).get(metric, []) for d in drives]
    return (c, b) if all(len(x) > 1 for x in c + b) else None


def decide(rule: MetricRule, base: float, value: float, ci_lo: float, ci_hi: float) -> str:
    """regressed / improved only past the threshold AND with a CI of the change excluding 0."""
    delta = value - base
    limit = rule.threshold * abs(base) if rule.relative else rule.threshold
    significant = bool(ci_lo > 0 or ci_hi < 0)  # a NaN CI (fewer than 2 drives) is never significant
    if abs(delta) <= limit or not significant:
        return "ok"
    worse = delta > 0 if rule.direction == "lower" else delta < 0
    return "regressed" if worse else "improved"


def _metric_flag(
    gate: Gate,
    rule: MetricRule,
    method: str,
    cond: str,
    metric: str,
    cur: Cell,
    base: Cell,
    drives: list[str],
    same_machine: bool,
) -> dict:
    if rule.same_machine and not same_machine:
        return _flag(method, cond, metric, "not comparable", reason="baseline from another machine")
    paired = [d for d in drives if metric in cur.values.get(d, {}) and metric in base.values.get(d, {})]
    if len(paired) < gate.meta.min_drives:
        return _flag(
            method,
            cond,
            metric,
            "not comparable",
            reason=f"{len(paired)} drives with the metric on both sides (need {gate.meta.min_drives})",
        )
    b = np.array([base.values[d][metric] for d in paired])
    c = np.array([cur.values[d][metric] for d in paired])
    reruns = _reruns(cur, base, paired, metric)
    mark, bm, cm, ci = judge(rule, b, c, gate.meta, reruns=reruns)
    extra = {"ci_over": "drives x reruns"} if reruns is not None else {}
    return _flag(method, cond, metric, mark, bm, cm, ci, drives=len(paired), **extra)


def _cell_flags(gate: Gate, method: str, cond: str, cur: Cell, base: Cell | None, same_machine: bool) -> list[dict]:
    names = sorted({k for v in cur.values.values() for k in v})
    gated = [n for n in names if gate.rule(method, n) is not None]
    if base is None:
        return [_flag(method, cond, n, "not comparable", reason="not in the baseline") for n in [STATUS_METRIC, *gated]]
    drives = _same_drives(cur, base)
    out = _status_flags(method, cond, cur, base, drives) if cond != ALL_CONDITIONS else []
    base_names = {k for v in base.values.values() for k in v}
    for n in sorted(set(gated) | base_names):
        rule = gate.rule(method, n)
        if rule is not None:  # gated names have a rule; baseline-only names only when one matches
            out.append(_metric_flag(gate, rule, method, cond, n, cur, base, drives, same_machine))
    return out


def compare(record: dict, baseline: dict, gate: Gate) -> list[dict]:
    """Flags of ``record`` against ``baseline``: one per (method, condition, gated metric),
    plus a ``status`` flag per (method, condition)."""
    cur, base = cells(record), cells(baseline)
    same_machine = _machine(record) is not None and _machine(record) == _machine(baseline)
    flags = []
    for (method, cond), c in sorted(cur.items()):
        flags += _cell_flags(gate, method, cond, c, base.get((method, cond)), same_machine)
    for method, cond in sorted(set(base) - set(cur)):
        flags.append(_flag(method, cond, STATUS_METRIC, "not comparable", reason="in the baseline, not in this run"))
    return flags


def _machine(record: dict) -> str | None:
    m = record.get("machine")
    return m.get("id") if isinstance(m, dict) else m


def gate_failed(flags: list[dict]) -> bool:
    return any(f["mark"] in GATING_MARKS for f in flags)
