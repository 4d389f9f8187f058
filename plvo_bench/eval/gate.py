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

    alpha = 0.05                      # record-level false-alarm rate (all marks together)
    p_value = "both"                  # both | sign-flip | bootstrap: the p-value of one mark
    multiplicity = "holm"             # holm | bh | none: adjustment over the record's marks
    min_comparable = 0.5              # below this share of planned marks compared: the gate fails
    tracking_drop_pp = 0.0            # a drive whose tracked % fell by more: its cell earns no 'improved'

A change is flagged only when |mean difference| exceeds the threshold **and** the
multiplicity-adjusted test over the drives both have (same dataset key) rejects "no change"
at ``alpha``: one noisy drive cannot raise an alarm, a tiny-but-consistent change is not
one either, and ~300 marks do not add up to a false alarm on most nights.

The p-value of a mark (``p_value = "both"``) is the larger of two two-sided p-values of the
per-drive paired differences: the exact sign-flip randomization test (valid for any number
of drives when record and baseline are exchangeable under no change; its smallest p is
2^(1-n)) and the share of paired-bootstrap replicates beyond 0 (drives x reruns for
stochastic methods, so rerun noise still counts; the plain share, so that the bootstrap's
resolution 2 / (B + 1) does not cap what Holm can reject). The bootstrap alone is far too optimistic
with few drives: with 8 drives of pure noise it gave p <= 0.01 in 5.2 % of 2000 trials and
p <= 0.05/300 in 2.3 % of 1500 (B = 20000), i.e. a 300-mark record would false-alarm most
nights; the sign flip gave 0.7 % and 0 % (``tests/test_gate_stats.py`` repeats a smaller
check). Holm's step-down adjustment over every mark with a p-value (benchmarks included)
keeps P(any false mark) <= alpha under any dependence between the marks (they share runs
and drives); Benjamini-Hochberg (``bh``) has more power when a real change moves many
marks but controls the false-discovery share, which bounds the any-false-mark chance only
when nothing changed and the marks are positively dependent. A mark whose drives are too
few for its test ever to reach ``alpha`` (sign flip: fewer than 6 drives) is ``not
comparable`` (it could never be flagged) and stays out of the family. The per-mark
bootstrap CI is kept in the flag for reading (``ci_low`` / ``ci_high``), as are ``p_value``,
``p_adjusted`` and ``candidate`` (the mark the threshold alone gives).

Tracking loss: when a paired drive's ``tracked_pct`` fell by more than ``tracking_drop_pp``
points, no metric of that (method, condition) cell -- nor of its pooled ``all`` cell -- is
marked ``improved``: such a mark becomes ``not comparable`` (reason "tracking fell on ...",
``tracking_fell`` lists the drives), since a run that lost frames can score a lower error
on what it kept; ``tracked_pct``'s own mark still says ``regressed`` when the fall is
significant. A comparison that could judge fewer than ``min_comparable`` of its planned
marks (not counted: metrics the baseline record never had, cells of the baseline this run
did not run) adds a ``comparable_share`` flag marked ``too little compared``, which fails
the gate like a regression.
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
from .stats import MULTIPLICITY, PairedTest, adjust_p, paired_test, paired_test_nested, sign_flip_min_p

ALL_CONDITIONS = "all"  # the pooled comparison over every (condition, drive) pair
DIRECTIONS = ("lower", "higher")
FLOOR_MARK = "too little compared"
GATING_MARKS = ("regressed", "new failure", FLOOR_MARK)  # marks that fail the gate (exit code, JUnit failure)
STATUS_METRIC = "status"
TRACKED_METRIC = "tracked_pct"
SHARE_METRIC = "comparable_share"
P_VALUES = ("both", "sign-flip", "bootstrap")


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
    alpha: float = 0.05
    p_value: str = "both"
    multiplicity: str = "holm"
    min_comparable: float = 0.5
    tracking_drop_pp: float = 0.0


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
    if not (math.isfinite(m.alpha) and 0.0 < m.alpha <= 0.5):
        raise ScenarioError(file, "gate.alpha", "a false-alarm rate in (0, 0.5]", m.alpha)
    if m.p_value not in P_VALUES:
        raise ScenarioError(file, "gate.p_value", " | ".join(P_VALUES), m.p_value)
    if m.multiplicity not in MULTIPLICITY:
        raise ScenarioError(file, "gate.multiplicity", " | ".join(MULTIPLICITY), m.multiplicity)
    if not (math.isfinite(m.min_comparable) and 0.0 <= m.min_comparable <= 1.0):
        raise ScenarioError(file, "gate.min_comparable", "a share in [0, 1]", m.min_comparable)
    if not (math.isfinite(m.tracking_drop_pp) and 0.0 <= m.tracking_drop_pp <= 100.0):
        raise ScenarioError(file, "gate.tracking_drop_pp", "percentage points in [0, 100]", m.tracking_drop_pp)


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
    renders: dict[str, str] = field(default_factory=dict)  # drive -> checksum of its bytes ("" unknown)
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
            c.renders[drive] = r.get("renders", "")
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
) -> tuple[str, float, float, PairedTest]:
    """(mark before the multiplicity adjustment, baseline mean, mean, the paired test) of
    paired per-drive values. ``reruns`` (current, baseline): per drive the values of a
    stochastic method's reruns, whose medians ``cur`` / ``base`` are; the bootstrap then
    resamples them too (nested bootstrap)."""
    if reruns is not None:
        test = paired_test_nested(reruns[0], reruns[1], level=meta.level, n_boot=meta.n_boot, seed=seed)
    else:
        test = paired_test(cur, base, level=meta.level, n_boot=meta.n_boot, seed=seed)
    b, v = float(base.mean()), float(cur.mean())
    cand = candidate(rule, b, v)
    p = mark_p(test, meta.p_value)
    return (cand if p <= meta.alpha else "ok"), b, v, test


def mark_p(test: PairedTest, how: str) -> float:
    """The p-value of one mark under ``gate.p_value`` (NaN: no test, never significant)."""
    p = {"both": test.p, "sign-flip": test.p_sign_flip, "bootstrap": test.p_bootstrap}[how]
    return p if math.isfinite(p) else float("nan")


def min_p(n: int, meta: GateMeta) -> float:
    """The smallest p-value ``gate.p_value`` can give with ``n`` drives (the bootstrap's: 2 / (B + 1))."""
    return 2.0 / (meta.n_boot + 1) if meta.p_value == "bootstrap" else sign_flip_min_p(n)


def _reruns(cur: Cell, base: Cell, drives: list[str], metric: str) -> tuple[list, list] | None:
    """Both sides' rerun values per drive when every drive has several on both sides, else
    None (a deterministic method, or a baseline recorded before reruns were kept)."""
    c = [cur.repeats.get(d, {}).get(metric, []) for d in drives]
    b = [base.repeats.get(d, {}).get(metric, []) for d in drives]
    return (c, b) if all(len(x) > 1 for x in c + b) else None


def candidate(rule: MetricRule, base: float, value: float) -> str:
    """regressed / improved when the change is past the rule's threshold, else ok (the test
    decides later whether the mark stands)."""
    delta = value - base
    limit = rule.threshold * abs(base) if rule.relative else rule.threshold
    if not abs(delta) > limit:
        return "ok"
    worse = delta > 0 if rule.direction == "lower" else delta < 0
    return "regressed" if worse else "improved"


def decide(rule: MetricRule, base: float, value: float, ci_lo: float, ci_hi: float) -> str:
    """The per-mark rule from a CI alone: regressed / improved past the threshold AND with a
    CI of the change excluding 0 (benchmark rounds, whose bootstrap has many rounds)."""
    significant = bool(ci_lo > 0 or ci_hi < 0)  # a NaN CI (fewer than 2 drives) is never significant
    return candidate(rule, base, value) if significant else "ok"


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
    mark, bm, cm, test = judge(rule, b, c, gate.meta, reruns=reruns)
    extra = {"ci_over": "drives x reruns"} if reruns is not None else {}
    stats = {
        "candidate": candidate(rule, bm, cm),
        "p_value": mark_p(test, gate.meta.p_value),
        "p_sign_flip": test.p_sign_flip,
        "p_bootstrap": test.p_bootstrap,
    }
    if min_p(len(paired), gate.meta) > gate.meta.alpha:  # the test cannot reject: the mark sees nothing
        reason = f"{len(paired)} drives: the {gate.meta.p_value} test cannot reach p <= {gate.meta.alpha:g}"
        return _flag(method, cond, metric, "not comparable", bm, cm, test.ci, drives=len(paired), reason=reason)
    return _flag(method, cond, metric, mark, bm, cm, test.ci, drives=len(paired), **stats, **extra)


def _tracking_fell(cur: Cell, base: Cell, drives: list[str], drop_pp: float) -> list[str]:
    """Drives whose tracked share fell by more than ``drop_pp`` points (a failed drive is a
    status flag, not here)."""
    out = []
    for d in drives:
        c, b = cur.values.get(d, {}).get(TRACKED_METRIC), base.values.get(d, {}).get(TRACKED_METRIC)
        if c is not None and b is not None and b - c > drop_pp:
            out.append(d)
    return out


def _cell_flags(
    gate: Gate, method: str, cond: str, cur: Cell, base: Cell | None, same_machine: bool, known: set[str]
) -> list[dict]:
    """``known``: every metric name of the baseline record (a metric it never had is not planned)."""
    names = sorted({k for v in cur.values.values() for k in v})
    gated = [n for n in names if gate.rule(method, n) is not None]
    if base is None:
        return [_flag(method, cond, n, "not comparable", reason="not in the baseline") for n in [STATUS_METRIC, *gated]]
    drives = _same_drives(cur, base)
    other = other_renders(cur, base, drives)
    if other:
        # other bytes under the same settings (another machine's JIT / denoiser): nothing to judge
        why = f"{OTHER_RENDERS}: {len(other)} of {len(drives)} drives' checksums differ from the baseline's"
        return [_flag(method, cond, n, "not comparable", reason=why) for n in [STATUS_METRIC, *gated]]
    out = _status_flags(method, cond, cur, base, drives) if cond != ALL_CONDITIONS else []
    fell = _tracking_fell(cur, base, drives, gate.meta.tracking_drop_pp)
    base_names = {k for v in base.values.values() for k in v}
    for n in sorted(set(gated) | base_names):
        rule = gate.rule(method, n)
        if rule is None:  # gated names have a rule; baseline-only names only when one matches
            continue
        f = _metric_flag(gate, rule, method, cond, n, cur, base, drives, same_machine)
        if n not in known:
            f.update(reason="metric not in the baseline record (added after it was accepted)", planned=False)
        if fell and n != TRACKED_METRIC:
            f["tracking_fell"] = fell
        out.append(f)
    return out


OTHER_RENDERS = "other renders"


def other_renders(cur: Cell, base: Cell, drives: list[str]) -> list[str]:
    """Drives whose render checksums are known on both sides and differ."""
    return [d for d in drives if cur.renders.get(d) and base.renders.get(d) and cur.renders[d] != base.renders[d]]


def renders_note(record: dict, baseline: dict) -> str | None:
    """One line when the baseline was made on other renders than this record (None if not)."""
    cur = {(r["condition"], r["sequence"]): r.get("renders", "") for r in record.get("runs", [])}
    base = {(r["condition"], r["sequence"]): r.get("renders", "") for r in baseline.get("runs", [])}
    both = [k for k in cur if cur[k] and base.get(k)]
    differ = [k for k in both if cur[k] != base[k]]
    if not differ:
        return None
    isa = [
        (rec.get("machine") or {}).get("isa", "?") if isinstance(rec.get("machine"), dict) else "?"
        for rec in (baseline, record)
    ]
    return (
        f"baseline made on other renders: {len(differ)} of {len(both)} sequences differ "
        f"(baseline ISA {isa[0]}, this run {isa[1]}); those marks are 'not comparable: {OTHER_RENDERS}'. "
        "Share one render cache (or a frozen release) between runners: docs/suites-and-gate.md"
    )


def raw_flags(record: dict, baseline: dict, gate: Gate) -> list[dict]:
    """One flag per (method, condition, gated metric) plus a ``status`` flag per (method,
    condition), each judged alone (before :func:`finish`)."""
    cur, base = cells(record), cells(baseline)
    known = {k for r in baseline.get("runs", []) for k in (r.get("metrics") or {})}
    same_machine = _machine(record) is not None and _machine(record) == _machine(baseline)
    flags = []
    for (method, cond), c in sorted(cur.items()):
        flags += _cell_flags(gate, method, cond, c, base.get((method, cond)), same_machine, known)
    for method, cond in sorted(set(base) - set(cur)):
        flags.append(
            _flag(
                method,
                cond,
                STATUS_METRIC,
                "not comparable",
                reason="in the baseline, not in this run",
                planned=False,
            )
        )
    return flags


def finish(flags: list[dict], gate: Gate) -> list[dict]:
    """The record-level rules over all of a comparison's flags (benchmarks included): the
    multiplicity adjustment, the tracking rule and the comparable-share floor (module doc)."""
    tested = [f for f in flags if isinstance(f.get("p_value"), float) and math.isfinite(f["p_value"])]
    adjusted = adjust_p([f["p_value"] for f in tested], gate.meta.multiplicity)
    for f, p in zip(tested, adjusted):
        f["p_adjusted"] = float(p)
        f["mark"] = f["candidate"] if p <= gate.meta.alpha else "ok"
        f["multiplicity"] = f"{gate.meta.multiplicity} over {len(tested)} marks"
    for f in flags:
        if f["mark"] == "improved" and f.get("tracking_fell"):
            n = len(f["tracking_fell"])
            f.update(mark="not comparable", reason=f"tracking fell on {n} drive(s): an improvement is not credited")
    return flags + floor_flags(flags, gate)


def comparable_share(flags: list[dict]) -> tuple[float, int]:
    """(share of the planned marks that were judged, planned marks). A mark refused for lost
    tracking was judged; metrics the baseline never had and cells this run did not run were
    not planned."""
    planned = [f for f in flags if f.get("planned", True) and f["metric"] != SHARE_METRIC]
    judged = [f for f in planned if f["mark"] != "not comparable" or f.get("tracking_fell")]
    return (len(judged) / len(planned) if planned else 0.0), len(planned)


def floor_flags(flags: list[dict], gate: Gate) -> list[dict]:
    share, n = comparable_share(flags)
    if gate.meta.min_comparable == 0 or (n and share >= gate.meta.min_comparable):
        return []
    why = f"{share:.0%} of {n} planned marks compared (floor {gate.meta.min_comparable:.0%})"
    return [_flag("*", ALL_CONDITIONS, SHARE_METRIC, FLOOR_MARK, gate.meta.min_comparable, share, reason=why)]


def compare(record: dict, baseline: dict, gate: Gate) -> list[dict]:
    """Flags of ``record`` against ``baseline``: :func:`raw_flags` under the record-level
    rules of :func:`finish`."""
    return finish(raw_flags(record, baseline, gate), gate)


def _machine(record: dict) -> str | None:
    m = record.get("machine")
    return m.get("id") if isinstance(m, dict) else m


def gate_failed(flags: list[dict]) -> bool:
    return any(f["mark"] in GATING_MARKS for f in flags)
