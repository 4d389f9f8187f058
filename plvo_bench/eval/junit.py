"""JUnit XML of a nightly gate run: what CI systems (Jenkins, GitLab, GitHub reporters) read.

One ``<testcase>`` per *planned* (method, condition, metric), so that the set of cases is
the same every night for the same suite and gate rules (CI test-history views follow a case
by its name): for every (method, condition) the suite ran -- and the pooled ``all`` of each
method -- a ``status`` case and one case per metric of :data:`plvo_bench.eval.record.RUN_METRICS`
that the run's mode can have and a gate rule matches, plus the record-level
``comparable_share`` case when the gate has a floor. ``<failure>`` for ``regressed``, ``new
failure`` and ``too little compared``; ``<skipped message="reason">`` for ``not comparable``,
for a planned case the comparison produced no mark for (neither side measured the metric),
and for every case when no baseline was compared; a pass otherwise (``ok``, ``improved``,
``fixed``; the mark is in ``system-out``). Flags outside the plan (benchmarks, cells only the
baseline has) follow as further cases.

``time`` of a case: the wall seconds of the work units (VO run + evaluation, every rerun)
that produced its (method, condition) cell -- for ``all``, every unit of the method --
shared evenly by the cell's cases, so a class's time is its cell's cost. A case whose cell has
no timed unit (record-level and benchmark cases, records written before units were timed)
has no ``time`` attribute: unknown, never a measured 0. ``testsuite time`` is the record's
``wall_s`` (rendering, every unit and the comparison). Properties: run id, commit and dirty
flag (:func:`plvo_bench.provenance.git_state`), baseline, suite and gate files, overrides.
Valid under Jenkins' ``junit-10.xsd`` (``tests/test_gate_output.py`` checks its rules).
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET

from ..errors import PlvoError
from .gate import ALL_CONDITIONS, GATING_MARKS, SHARE_METRIC, STATUS_METRIC, Gate, comparable_share
from .record import mode_metrics, mode_of

# Characters XML 1.0 cannot hold at all (control characters, surrogates, U+FFFE/U+FFFF):
# ElementTree writes them and the file is then not well-formed for every CI reader.
_XML_INVALID = re.compile("[^\u0009\u000a\u000d\u0020-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")


class JunitError(PlvoError):
    pass


def _name(kind: str, value: object) -> str:
    """A test-case name part (method, condition, metric, suite): refused, not mangled, when
    XML cannot hold it, so that two cases never collapse into one name."""
    s = str(value)
    bad = _XML_INVALID.search(s)
    if bad:
        raise JunitError(
            f"junit: {kind} {s[:60]!r} holds the character U+{ord(bad.group()):04X}, which XML cannot hold"
        )
    return s


def _text(value: object) -> str:
    """Free text (reasons, messages): characters XML cannot hold become U+FFFD."""
    return _XML_INVALID.sub("\ufffd", str(value))


def _num(v) -> str:
    return "-" if v is None else f"{v:.6g}"


def _time(seconds: float | None) -> dict:
    """A ``time`` attribute in junit-10.xsd's SUREFIRE_TIME form (none when unknown)."""
    return {} if seconds is None else {"time": f"{seconds:.3f}"}


def _mark_text(f: dict) -> str:
    return _text(
        f"{f['mark']}: baseline {_num(f.get('baseline_value'))} -> {_num(f.get('value'))} "
        f"(change {_num(f.get('delta'))}, CI [{_num(f.get('ci_low'))}, {_num(f.get('ci_high'))}]"
        + (f", p {_num(f['p_adjusted'])} adjusted ({f.get('multiplicity')})" if "p_adjusted" in f else "")
        + (f"; {f['reason']}" if f.get("reason") else "")
        + ")"
    )


def _case(parent: ET.Element, suite: str, f: dict, seconds: float | None) -> str:
    method, cond, metric = (_name(k, f[k]) for k in ("method", "condition", "metric"))
    case = ET.SubElement(parent, "testcase", classname=f"{suite}.{method}.{cond}", name=metric, **_time(seconds))
    text = _mark_text(f)
    if f["mark"] in GATING_MARKS:
        ET.SubElement(case, "failure", message=text, type=f["mark"]).text = text
        return "failure"
    if f["mark"] == "not comparable":
        ET.SubElement(case, "skipped", message=_text(f"not comparable: {f.get('reason') or 'no reason given'}"))
        return "skipped"
    ET.SubElement(case, "system-out").text = text
    return "pass"


Key = tuple[str, str, str]


def planned_cases(record: dict, gate: Gate) -> list[Key]:
    """(method, condition, metric) of every case the suite and the gate's rules plan, in a
    fixed order: a function of the record's runs (one per planned unit, failed ones included)
    and the rules, never of which numbers a night produced."""
    methods = sorted({r["method"] for r in record.get("runs", [])})
    conds = sorted({r["condition"] for r in record.get("runs", [])})
    ran = {(r["method"], r["condition"]) for r in record.get("runs", [])}
    out: list[Key] = []
    for m in methods:
        gated = [n for n in mode_metrics(mode_of(m)) if gate.rule(m, n) is not None]
        for c in [c for c in conds if (m, c) in ran] + [ALL_CONDITIONS]:
            out += [(m, c, STATUS_METRIC)] if c != ALL_CONDITIONS else []
            out += [(m, c, n) for n in gated]
    if gate.meta.min_comparable > 0:
        out.append(("*", ALL_CONDITIONS, SHARE_METRIC))
    return out


def _placeholder(key: Key, flags: list[dict], gate: Gate | None) -> dict:
    """The mark of a planned case the comparison gave no flag."""
    method, cond, metric = key
    f = {"method": method, "condition": cond, "metric": metric, "mark": "not comparable"}
    if not flags:
        return {**f, "reason": "no baseline compared"}
    if metric == SHARE_METRIC and gate is not None:  # no floor flag: the floor held
        share, n = comparable_share(flags)
        why = f"{share:.0%} of {n} planned marks compared (floor {gate.meta.min_comparable:.0%})"
        return {**f, "mark": "ok", "baseline_value": gate.meta.min_comparable, "value": share, "reason": why}
    key_status = (method, cond, STATUS_METRIC)
    status = next((g for g in flags if (g["method"], g["condition"], g["metric"]) == key_status), None)
    if status is not None and status["mark"] == "not comparable":  # the whole cell was not compared
        return {**f, "reason": status.get("reason")}
    return {**f, "reason": "not measured: no drive of this run or of the baseline has it"}


def _cell_seconds(record: dict) -> dict[tuple[str, str], float]:
    """(method, condition) -> wall seconds of its timed units; (method, 'all') -> the method's."""
    out: dict[tuple[str, str], float] = {}
    for r in record.get("runs", []):
        w = r.get("wall_s")
        if isinstance(w, (int, float)) and not isinstance(w, bool) and math.isfinite(w):
            for cell in ((r["method"], r["condition"]), (r["method"], ALL_CONDITIONS)):
                out[cell] = out.get(cell, 0.0) + float(w)
    return out


def _cases(record: dict, flags: list[dict], gate: Gate | None) -> list[dict]:
    """The flags to write, one per case: the plan's (a placeholder where no flag came), then
    every flag outside it. Without ``gate`` the plan is unknown: the flags alone, or every
    aggregate metric when nothing was compared."""
    if gate is None:
        return flags or _unjudged(record)
    by_key = {(f["method"], f["condition"], f["metric"]): f for f in flags}
    plan = planned_cases(record, gate)
    planned = set(plan)
    return [by_key.get(k) or _placeholder(k, flags, gate) for k in plan] + [
        f for f in flags if (f["method"], f["condition"], f["metric"]) not in planned
    ]


def _unjudged(record: dict) -> list[dict]:
    """Without a baseline (and no gate to plan with) every aggregate metric is a skipped case."""
    return [
        {
            "method": a["method"],
            "condition": a["condition"],
            "metric": m,
            "mark": "not comparable",
            "value": v,
            "reason": "no baseline compared",
        }
        for a in record.get("aggregate", [])
        for m, v in sorted(a["metrics"].items())
    ]


def _dirty(v: object) -> str:
    return "" if v is None else ("true" if v else "false")


def _properties(ts: ET.Element, record: dict) -> None:
    props = ET.SubElement(ts, "properties")
    values = {k: record.get(k) for k in ("run_id", "git_commit")}
    values["git_dirty"] = _dirty(record.get("git_dirty"))
    if record.get("git_commit_reason"):
        values["git_commit_reason"] = record["git_commit_reason"]
    values.update({k: record.get(k) for k in ("baseline", "suite_file", "gate_file")})
    values["overrides"] = " ".join(str(o) for o in record.get("overrides") or [])
    for k, v in values.items():  # an absent value is empty, never the string "None"
        ET.SubElement(props, "property", name=k, value="" if v is None else _text(v))


def junit_xml(record: dict, flags: list[dict], gate: Gate | None = None) -> str:
    """The JUnit file of ``record`` judged by ``flags``; ``gate``: the rules the flags came
    from, which plan the case set (module doc)."""
    suite = _name("suite", record.get("suite", "suite"))
    root = ET.Element("testsuites", name="plvo-bench nightly")
    ts = ET.SubElement(
        root,
        "testsuite",
        name=f"nightly.{suite}",
        timestamp=record.get("created", ""),
        hostname=_text((record.get("machine") or {}).get("hostname", "")),
    )
    _properties(ts, record)
    cases = _cases(record, flags, gate)
    seconds = _cell_seconds(record)
    per_cell: dict[tuple[str, str], int] = {}
    for f in cases:
        per_cell[(f["method"], f["condition"])] = per_cell.get((f["method"], f["condition"]), 0) + 1
    outcomes = []
    for f in cases:
        cell = (f["method"], f["condition"])
        t = seconds.get(cell)
        outcomes.append(_case(ts, suite, f, None if t is None else t / per_cell[cell]))
    counts = {k: str(outcomes.count(k)) for k in ("failure", "skipped")}
    wall = record.get("wall_s")
    for el in (root, ts):
        el.set("tests", str(len(outcomes)))
        el.set("failures", counts["failure"])
        el.set("errors", "0")
        if isinstance(wall, (int, float)) and not isinstance(wall, bool) and math.isfinite(wall) and wall >= 0:
            el.set("time", f"{wall:.3f}")
    ts.set("skipped", counts["skipped"])
    ET.indent(root)
    return '<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"
