"""The nightly gate's result record: built from the suite's run results, read back, compared
with an accepted baseline (the gate's rules: :mod:`plvo_bench.eval.gate`).

A record holds the commit, machine id, package versions, the drives (sequence, condition,
dataset key, seed), one run per (method, condition, sequence) -- the median over a
stochastic peer's reruns -- with the gate's metrics, speed ratios to the gate's reference
method on the same drive, and the aggregate per (method, condition). ``plvo-bench nightly``
(:mod:`plvo_bench.harness.nightly`) runs the suite and writes the record, flags and JUnit.
The keys are read by the gate, the history and the dashboard: keep them.
"""

from __future__ import annotations

import fnmatch
import hashlib
import json
import logging
import math
import os
import platform
import uuid
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from ..errors import PlvoError, _short
from ..paths import NAME_RULE, is_safe_name, project_path, project_root
from ..provenance import git_state, package_versions
from .bench_gate import compare_benchmarks
from .gate import Gate, aggregate, finish, raw_flags

log = logging.getLogger(__name__)

RECORD_SCHEMA = 1
RECORD_KIND = "plvo-bench nightly record"
DEFAULT_BASELINES = project_root() / "results" / "baselines"
PACKAGES = (
    "plvo-bench",
    "numpy",
    "scipy",
    "opencv-contrib-python-headless",
    "evo",
    "torch",
    "mitsuba",
    "drjit",
    "pyoidn",
    "pyorbslam3",
)
SPEED_RATIOS = {"fps": "fps_ratio", "cpu_s": "cpu_ratio"}  # metric -> its ratio to the reference


# ----------------------------------------------------------------------------- provenance


def git_commit() -> str | None:
    """HEAD's hash of this package's own checkout (never the cwd's repository), None outside one."""
    return git_state()["commit"]


def machine_info() -> dict:
    """A stable id for this machine (/etc/machine-id, else host + hardware) and what it is."""
    mid = None
    for p in ("/etc/machine-id", "/var/lib/dbus/machine-id"):
        try:
            mid = Path(p).read_text().strip() or None
        except OSError:
            continue
        if mid:
            break
    host = platform.node()
    if mid is None:
        mid = hashlib.sha256(f"{host}|{platform.machine()}|{platform.processor()}".encode()).hexdigest()[:32]
    return {
        "id": mid,
        "hostname": host,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
    }


# ----------------------------------------------------------------------------- run metrics


def _ratio_or_none(d: dict, key: str) -> float | None:
    v = d.get(key)
    return float(v) if isinstance(v, (int, float)) else None


def run_metrics(m: dict, cpu_s: float | None) -> dict[str, float]:
    """The gate's per-drive numbers from a run's metrics.json (absent: not measured)."""
    t = m["trajectory"]
    rpe = [v for v in (t.get("rpe_distance") or {}).values() if v]
    out = {"ate_rmse_m": t["ate"]["rmse"], "tracked_pct": m["tracking"]["frames_tracked_pct"]}
    if rpe:  # the longest RPE distance the drive allows
        out.update(rpe_trans_pct=rpe[-1]["trans_pct"], rpe_rot_deg_per_100m=rpe[-1]["rot_deg_per_100m"])
    out.update(drift_metrics(t))
    out.update(_inlier_metrics(m.get("inliers") or {}, m.get("mode", "both")))
    out.update(_match_metrics(m.get("matching", {}), m.get("mode", "both")))
    if (fps := _ratio_or_none(m.get("timing", {}), "fps")) is not None:
        out["fps"] = fps
    if cpu_s is not None:
        out.update(cpu_s=cpu_s, n_frames=float(m["tracking"]["n_frames"]))
    return {k: float(v) for k, v in out.items() if v is not None}


def drift_metrics(t: dict) -> dict[str, float]:
    """KITTI-style segment errors and GT-restarted window drift of a metrics.json
    ``trajectory`` section (eval/trajectory.py); absent in runs evaluated before them."""
    out: dict[str, float] = {}
    for prefix, key in (("seg", "segments"), ("drift_window", "drift_window")):
        sec = t.get(key) or {}
        for k in ("trans_pct", "rot_deg_per_100m"):
            if isinstance(sec.get(k), (int, float)):
                out[f"{prefix}_{k}"] = float(sec[k])
    return out


def _inlier_metrics(inl: dict, mode: str) -> dict[str, float]:
    """Pooled pose-solver inlier ratio of the feature kinds the mode uses."""
    out: dict[str, float] = {}
    for kind in ("points", "lines"):
        v = (inl.get(kind) or {}).get("ratio_pooled")
        if mode in (kind, "both") and isinstance(v, (int, float)):
            out[f"{kind[:-1]}_inlier_ratio"] = float(v)
    return out


def _match_metrics(match: dict, mode: str) -> dict[str, float]:
    """Detections and matches per frame pair of the feature kinds the mode uses, and
    precision / recall against GT where there were matches to judge."""
    out: dict[str, float] = {}
    pairs = match.get("n_pairs") or 0
    for kind in ("points", "lines"):
        s = match.get(kind) or {}
        if mode not in (kind, "both") or not pairs:
            continue
        if s.get("detections") is not None:  # None: not exposed (a measured 0 would read as a blind detector)
            out[f"{kind[:-1]}_detections_per_pair"] = s["detections"] / pairs
        if s.get("matches") is not None:  # None: a peer that exposes no matches (no measured 0)
            out[f"{kind[:-1]}_matches_per_pair"] = s["matches"] / pairs
        if match.get("gt_evaluated") and s.get("matches"):
            for k in ("precision", "recall"):
                if (v := _ratio_or_none(s, k)) is not None:
                    out[f"{kind[:-1]}_{k}"] = v
    return out


# ----------------------------------------------------------------------------- record


def merge_repeats(results: list[dict]) -> list[dict]:
    """One run per (method, condition, sequence): the median over its reruns of each metric
    (a stochastic peer is compared on medians); failed if every rerun failed."""
    groups: dict[tuple, list[dict]] = {}
    for r in results:
        groups.setdefault((r["method"], r["condition"], r["sequence"]), []).append(r)
    runs = []
    for (method, cond, seq), rs in sorted(groups.items()):
        ok = [r for r in rs if r.get("ok")]
        names = sorted({k for r in ok for k in r["metrics"]})
        metrics = {n: float(np.median([r["metrics"][n] for r in ok if n in r["metrics"]])) for n in names}
        run = {
            "method": method,
            "condition": cond,
            "sequence": seq,
            "key": rs[0]["key"],
            # digest of the sequence's bytes (dataset.identity.render_checksum); "" when unknown
            "renders": rs[0].get("renders", ""),
            "ok": bool(ok),
            "repeats": len(rs),
            "metrics": metrics,
        }
        if len(rs) > 1:
            run["repeat_metrics"] = [r.get("metrics") for r in rs]
        walls = [r["wall_s"] for r in rs if _nonneg(r.get("wall_s"))]
        if walls:  # every rerun's wall time: what producing this run's numbers cost (JUnit case times)
            run["wall_s"] = float(sum(walls))
        if not ok:
            run["error"] = rs[0].get("error")
        runs.append(run)
    return runs


DRIFT_HEADLINE = ("seg_trans_pct", "seg_rot_deg_per_100m", "drift_window_trans_pct", "drift_window_rot_deg_per_100m")
# the flat per-run numbers of a suite row (suites/units.py _headline)
SUITE_HEADLINE = (
    "ate_rmse_m",
    "tracked_pct",
    "path_length_m",
    "rpe_trans_pct",
    "rpe_rot_deg_per_100m",
    *DRIFT_HEADLINE,
    "point_precision",
    "point_recall",
    "line_precision",
    "line_recall",
)


def median_of_repeats(rows: list[dict]) -> list[dict]:
    """One row per (sequence, condition, method): reruns of a stochastic method become their
    median per metric, with ``repeats``, ``repeats_ok`` and ``spread`` = [min, max] beside it;
    a row whose every rerun failed stays a failure."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["sequence"], r["condition"], r["method"]), []).append(r)
    out = []
    for group in groups.values():
        if len(group) == 1:
            out.append({k: v for k, v in group[0].items() if k != "repeat"})
            continue
        ok = [r for r in group if r.get("ok")]
        base = {k: v for k, v in (ok or group)[0].items() if k not in (*SUITE_HEADLINE, "repeat", "unit")}
        row = {**base, "repeats": len(group), "repeats_ok": len(ok)}
        if ok:
            for m in SUITE_HEADLINE:
                vals = [float(r[m]) for r in ok if r.get(m) is not None]
                row[m] = float(np.median(vals)) if vals else None
                if vals:
                    row.setdefault("spread", {})[m] = [min(vals), max(vals)]
        out.append(row)
    return out


def add_speed_ratios(runs: list[dict], reference: str, min_timed_s: float) -> None:
    """fps_ratio / cpu_ratio: the method's number over the reference method's on the same
    drive in the same run, so a slower machine or a busy night cancels out; cpu_s_per_frame
    for same-machine baselines. Only drives whose VO took at least ``min_timed_s`` CPU
    seconds on both sides get them: shorter ones time the scheduler, not the method."""

    def timed(m: dict | None) -> bool:
        return m is not None and m.get("cpu_s", 0.0) >= min_timed_s

    ref = {(r["condition"], r["sequence"]): r["metrics"] for r in runs if r["method"] == reference and r["ok"]}
    for r in runs:
        m, base = r["metrics"], ref.get((r["condition"], r["sequence"]))
        if not r["ok"] or not timed(m):
            continue
        m["cpu_s_per_frame"] = m["cpu_s"] / max(1.0, m.get("n_frames", 1.0))
        if r["method"] == reference or base is None or not timed(base):
            continue
        for metric, ratio in SPEED_RATIOS.items():
            if metric in m and base.get(metric):
                m[ratio] = m[metric] / base[metric]


def new_run_id(created: datetime) -> str:
    return f"{created.strftime('%Y%m%dT%H%M%SZ')}-{uuid.uuid4().hex[:8]}"


def build_record(
    suite_name: str,
    suite_file: str | Path,
    sequences: list[dict],
    results: list[dict],
    gate: Gate,
    *,
    overrides: list[str],
    baseline: str | None,
    created: datetime,
    wall_s: float,
) -> dict:
    """The record of one nightly: ``results`` are the work units' dicts (``ok``, ``metrics``
    and the unit's ids: method, condition, sequence, key, repeat), ``sequences`` the drives."""
    runs = merge_repeats(results)
    add_speed_ratios(runs, gate.meta.reference, gate.meta.min_timed_s)
    state = git_state()  # the provenance commit and dirty flag (provenance.py), read once
    record = {
        "schema": RECORD_SCHEMA,
        "kind": RECORD_KIND,
        "run_id": new_run_id(created),
        "created": created.strftime("%Y-%m-%dT%H:%M:%S.%fZ"),
        "git_commit": state["commit"],
        "git_dirty": state["dirty"],
        **({"git_commit_reason": state["commit_reason"]} if state.get("commit_reason") else {}),
        "machine": machine_info(),
        "packages": package_versions(PACKAGES, installed_only=True),
        "suite": suite_name,
        "suite_file": project_path(suite_file),
        "gate_file": project_path(gate.path),
        "baseline": baseline,
        "overrides": list(overrides),
        "reference": gate.meta.reference,
        "sequences": sequences,
        "runs": runs,
        "wall_s": wall_s,
    }
    record["aggregate"] = aggregate(record)
    return record


# ----------------------------------------------------------------------------- baselines


def baseline_path(name: str, baselines: str | Path = DEFAULT_BASELINES) -> Path:
    if not is_safe_name(name):
        raise PlvoError(f"baseline name {name!r}: expected {NAME_RULE}")
    return Path(baselines) / f"{name}.json"


def read_record(path: str | Path) -> dict:
    """A record or baseline file, checked (:func:`validate_record`) before anything reads it."""
    p = Path(path)
    try:
        rec = json.loads(p.read_text())
    except (OSError, ValueError) as e:
        raise PlvoError(f"{p}: not a readable nightly record ({type(e).__name__}: {e})") from e
    if not isinstance(rec, dict) or rec.get("kind") != RECORD_KIND or rec.get("schema") != RECORD_SCHEMA:
        raise PlvoError(f"{p}: expected a nightly record (kind {RECORD_KIND!r}, schema {RECORD_SCHEMA})")
    validate_record(rec, p)
    return rec


# ----------------------------------------------------------------------------- validation


class RecordError(PlvoError):
    """A record or baseline whose shape or numbers cannot be compared (CLI: one line, rc 2)."""


INF = math.inf
# Physical range of every per-drive metric a record may hold: (glob, low, high, low included).
# The first glob that matches decides; a metric no glob matches is refused (a record holds
# only what run_metrics / add_speed_ratios write). Error percentages have no upper bound: a
# lost VO's segment error can exceed the segment's length.
METRIC_RANGES: tuple[tuple[str, float, float, bool], ...] = (
    ("tracked_pct", 0.0, 100.0, True),  # share of frames, %
    ("*_precision", 0.0, 1.0, True),  # shares
    ("*_recall", 0.0, 1.0, True),
    ("*_inlier_ratio", 0.0, 1.0, True),
    ("*_ratio", 0.0, INF, False),  # speed ratios to the reference method: > 0
    ("ate_rmse_m", 0.0, INF, True),  # errors
    ("rpe_*", 0.0, INF, True),
    ("seg_*", 0.0, INF, True),
    ("drift_window_*", 0.0, INF, True),
    ("path_length_m", 0.0, INF, True),
    ("*_per_pair", 0.0, INF, True),  # counts per frame pair
    ("n_frames", 0.0, INF, True),
    ("fps", 0.0, INF, False),
    ("cpu_s", 0.0, INF, True),
    ("cpu_s_per_frame", 0.0, INF, True),
)


# Every per-drive metric name run_metrics / add_speed_ratios can write, in report order: the
# catalogue the JUnit case set is planned from (eval/junit.py), so that it does not depend on
# which numbers one night happened to produce.
RUN_METRICS = (
    "ate_rmse_m",
    "tracked_pct",
    "rpe_trans_pct",
    "rpe_rot_deg_per_100m",
    *DRIFT_HEADLINE,
    "point_inlier_ratio",
    "line_inlier_ratio",
    "point_detections_per_pair",
    "point_matches_per_pair",
    "point_precision",
    "point_recall",
    "line_detections_per_pair",
    "line_matches_per_pair",
    "line_precision",
    "line_recall",
    "fps",
    "cpu_s",
    "n_frames",
    "cpu_s_per_frame",
    "fps_ratio",
    "cpu_ratio",
)
# The unit of each metric, by the same kind of glob table as METRIC_RANGES (first match wins):
# stored beside every number in the SQLite history.
METRIC_UNITS: tuple[tuple[str, str], ...] = (
    ("tracked_pct", "% of frames"),
    ("*_precision", "share"),
    ("*_recall", "share"),
    ("*_inlier_ratio", "share"),
    ("bench_time_ratio", "x reference"),
    ("*_ratio", "x reference"),
    ("ate_rmse_m", "m"),
    ("path_length_m", "m"),
    ("*_trans_pct", "% of distance"),
    ("*_rot_deg_per_100m", "deg/100 m"),
    ("*_detections_per_pair", "detections/pair"),
    ("*_matches_per_pair", "matches/pair"),
    ("n_frames", "frames"),
    ("fps", "frames/s"),
    ("cpu_s", "CPU s"),
    ("cpu_s_per_frame", "CPU s/frame"),
    ("status", "failed drives"),
    ("comparable_share", "share"),
)


def metric_unit(name: str) -> str | None:
    """The unit of metric ``name`` (None: no glob of METRIC_UNITS declares it)."""
    return next((u for g, u in METRIC_UNITS if fnmatch.fnmatchcase(name, g)), None)


def mode_of(label: str) -> str:
    """The mode of a 'method/mode' run label ('both' when the label has none)."""
    return label.rsplit("/", 1)[1] if "/" in label else "both"


def mode_metrics(mode: str) -> tuple[str, ...]:
    """RUN_METRICS a run in ``mode`` can have: a points-only run has no line numbers and vice versa."""
    skip = {"points": "line_", "lines": "point_"}.get(mode)
    return tuple(n for n in RUN_METRICS if skip is None or not n.startswith(skip))


def metric_range(name: str) -> tuple[float, float, bool] | None:
    """(low, high, low included) of metric ``name``; None when no glob declares it."""
    return next(((lo, hi, inc) for g, lo, hi, inc in METRIC_RANGES if fnmatch.fnmatchcase(name, g)), None)


def _range_text(lo: float, hi: float, inc: bool) -> str:
    left = ">=" if inc else ">"
    return f"a finite number {left} {lo:g}" + ("" if hi == INF else f" and <= {hi:g}")


def check_metric(name: object, value: object) -> str | None:
    """What is wrong with one metric value (None: nothing)."""
    if not isinstance(name, str):
        return f"a metric name, got {name!r}"
    bounds = metric_range(name)
    if bounds is None:
        return "a known metric (no range declared for it in eval/record.py METRIC_RANGES)"
    lo, hi, inc = bounds
    if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
        if (value > lo or (inc and value == lo)) and value <= hi:
            return None
    return f"{_range_text(lo, hi, inc)}, got {_short(repr(value))}"


def validate_record(rec: dict, source: str | Path) -> None:
    """The shape the gate reads and every metric finite and in its physical range; the first
    problem is one line naming the file, the run and the metric (:class:`RecordError`)."""
    _expect(isinstance(rec.get("suite"), str) and rec["suite"], source, "suite", "a suite name", rec.get("suite"))
    m = rec.get("machine")
    _expect(m is None or isinstance(m, (str, dict)), source, "machine", "a machine id or table", m)
    runs = rec.get("runs")
    _expect(isinstance(runs, list), source, "runs", "a list of runs", runs)
    assert isinstance(runs, list)  # for the type checker: _expect raised otherwise
    for i, r in enumerate(runs):
        _check_run(r, i, source)
    if "benchmarks" in rec and rec["benchmarks"] is not None:
        _check_benchmarks(rec["benchmarks"], source)


def _expect(ok: object, source: str | Path, where: str, expected: str, got: object) -> None:
    if not ok:
        raise RecordError(f"{source}: {where}: expected {expected}, got {_short(repr(got))}")


RUN_STRINGS = ("method", "condition", "sequence")


def _check_run(r: object, i: int, source: str | Path) -> None:
    _expect(isinstance(r, dict), source, f"runs[{i}]", "a run table", r)
    assert isinstance(r, dict)
    for k in RUN_STRINGS:
        _expect(isinstance(r.get(k), str) and r[k], source, f"runs[{i}].{k}", "a non-empty string", r.get(k))
    where = f"run {i} ({r['method']} / {r['condition']} / {r['sequence']})"
    _expect(isinstance(r.get("key", ""), str), source, f"{where}: key", "a dataset key string", r.get("key"))
    _expect(isinstance(r.get("renders", ""), str), source, f"{where}: renders", "a checksum string", r.get("renders"))
    _expect(isinstance(r.get("ok"), bool), source, f"{where}: ok", "true or false", r.get("ok"))
    reps = r.get("repeats", 1)
    _expect(
        isinstance(reps, int) and not isinstance(reps, bool) and reps >= 1,
        source,
        f"{where}: repeats",
        "an integer >= 1",
        reps,
    )
    _check_metrics(r.get("metrics"), source, where)
    wall = r.get("wall_s")
    _expect(wall is None or _nonneg(wall), source, f"{where}: wall_s", "wall seconds, a finite number >= 0", wall)
    rm = r.get("repeat_metrics")
    if rm is not None:
        _expect(isinstance(rm, list), source, f"{where}: repeat_metrics", "a list (one table per rerun)", rm)
        for n, rerun in enumerate(rm):
            if rerun is not None:  # a failed rerun has no metrics
                _check_metrics(rerun, source, f"{where} rerun {n}")


def _check_metrics(m: object, source: str | Path, where: str) -> None:
    _expect(isinstance(m, dict), source, f"{where}: metrics", "a table of metric -> number", m)
    assert isinstance(m, dict)
    for name, value in m.items():
        problem = check_metric(name, value)
        if problem is not None:
            raise RecordError(f"{source}: {where}: metric {_short(repr(name))}: expected {problem}")


def _check_benchmarks(b: object, source: str | Path) -> None:
    _expect(isinstance(b, dict) and isinstance(b.get("items"), dict), source, "benchmarks", "a table with items", b)
    assert isinstance(b, dict)
    _expect(b.get("reference") in b["items"], source, "benchmarks.reference", "one of its items", b.get("reference"))
    for name, it in b["items"].items():
        where = f"benchmarks.items[{name!r}]"
        _expect(isinstance(it, dict), source, where, "a benchmark table", it)
        med, ratio, rounds = it.get("median_s"), it.get("ratio"), it.get("rounds", [])
        _expect(_nonneg(med), source, f"{where}.median_s", "a finite number >= 0", med)
        _expect(ratio is None or (_nonneg(ratio) and ratio > 0), source, f"{where}.ratio", "a finite number > 0", ratio)
        ok = isinstance(rounds, list) and all(_nonneg(x) for x in rounds)
        _expect(ok, source, f"{where}.rounds", "a list of finite seconds >= 0", rounds)


def _nonneg(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0


def load_baseline(name: str, baselines: str | Path, suite: str, explicit: bool) -> dict | None:
    """The accepted baseline ``name``; a missing one is an error only when named explicitly."""
    p = baseline_path(name, baselines)
    if not p.is_file():
        if explicit:
            raise PlvoError(
                f"--baseline {name}: {p} not found; accept a record first: "
                f"plvo-bench baseline accept RECORD --name {name}"
            )
        log.warning("no baseline %s: nothing compared; accept this run with 'plvo-bench baseline accept'", p)
        return None
    rec = read_record(p)
    if rec.get("suite") != suite:
        raise PlvoError(f"{p}: baseline of suite {rec.get('suite')!r}, this run is suite {suite!r}")
    return rec


def compare_with_baseline(record: dict, base: dict | None, gate: Gate) -> list[dict]:
    """The gate's flags of ``record`` against ``base`` (None: nothing compared), benchmark
    numbers included when the record carries them."""
    if not base:
        return []
    flags = raw_flags(record, base, gate)
    if "benchmarks" in record:
        flags += compare_benchmarks(record.get("benchmarks"), base.get("benchmarks"), gate)
    return finish(flags, gate)  # one family for the multiplicity control: the record's marks and its benchmarks


def accepted_record(rec: dict, name: str, source: str | Path, *, allow_overrides: bool = False) -> dict:
    """``rec`` stamped as the accepted baseline ``name``; a record made with ``--set`` (or
    ``--config``) is not the unmodified pipeline and is refused unless ``allow_overrides``."""
    if rec.get("overrides") and not allow_overrides:
        made = " ".join(o if str(o).startswith("--") else f"--set {o}" for o in rec["overrides"])  # older records
        raise PlvoError(
            f"{source}: made with {_short(made)}; a baseline is the unmodified pipeline "
            "(--allow-overrides to accept it anyway)"
        )
    return {
        **rec,
        "accepted": {
            "name": name,
            "at": datetime.now(timezone.utc).isoformat(),
            "from": str(source),
            "by_commit": git_commit(),
        },
    }
