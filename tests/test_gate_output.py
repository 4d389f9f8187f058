"""Gate output for CI consumers (issue 25 item 5): a stable JUnit case set with real times,
valid under Jenkins' junit-10.xsd; a versioned SQLite history with units, overrides, outcome
and reasons (a version-0 file migrated in place); dashboard charts whose ticks cover the
data, with baseline, overridden runs, identical series and hover; '-' for unexposed metrics."""

from __future__ import annotations

import copy
import json
import re
import sqlite3
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from helpers.run_metrics import SAMPLE_RUN_METRICS
from hypothesis import given, settings
from hypothesis import strategies as st

from plvo_bench.eval.gate import aggregate, compare, load_gate
from plvo_bench.eval.history import SCHEMA_VERSION, add_record, metric_points, open_history
from plvo_bench.eval.junit import junit_xml, planned_cases
from plvo_bench.eval.record import RUN_METRICS, merge_repeats, metric_unit, run_metrics
from plvo_bench.html.svg import BOTTOM, TOP, ChartPoint, H, line_chart, nice_ticks

ROOT = Path(__file__).resolve().parents[1]
GATE = load_gate(ROOT / "suites" / "gate.toml")
DRIVES = [f"d{i}" for i in range(10)]
ATE = np.array([1.0, 1.2, 0.8, 1.5, 0.9, 1.1, 1.3, 0.7, 1.0, 1.25])


def _record(scale=1.0, failed=(), precision=True, wall=2.0) -> dict:
    runs = []
    for d, a in zip(DRIVES, ATE):
        m = {"ate_rmse_m": float(a * scale), "tracked_pct": 90.0}
        if precision:  # only drives with GT-judged matches have it: the case set must not care
            m["point_precision"] = 0.8
        runs.append(
            {
                "method": "m/points",
                "condition": "clear",
                "sequence": d,
                "key": f"k{d}",
                "ok": d not in failed,
                "metrics": {} if d in failed else m,
                "wall_s": wall,
            }
        )
    return {"suite": "s", "created": "2025-01-01T00:00:00Z", "machine": {"id": "m"}, "runs": runs, "wall_s": 30.0}


def _cases(xml: str) -> list[tuple[str, str]]:
    return [(c.get("classname"), c.get("name")) for c in ET.fromstring(xml).iter("testcase")]


# ----------------------------------------------------------------------------- JUnit


def test_junit_case_set_is_the_plan_whatever_was_comparable():
    """Three nights of one suite: unchanged, a seeded regression with a failed drive, and one
    whose runs produced no precision; plus one with no baseline. Before: 93 / 72 / 78 cases."""
    base = _record()
    nights = [
        (_record(), compare(_record(), base, GATE)),
        (_record(1.5, failed=("d0",)), compare(_record(1.5, failed=("d0",)), base, GATE)),
        (_record(precision=False), compare(_record(precision=False), base, GATE)),
        (_record(), []),
    ]
    sets = [_cases(junit_xml(rec, flags, GATE)) for rec, flags in nights]
    assert all(s == sets[0] for s in sets), [len(s) for s in sets]
    assert len(set(sets[0])) == len(sets[0])  # no case twice
    plan = planned_cases(base, GATE)
    assert [(f"s.{m}.{c}", n) for m, c, n in plan] == sets[0]
    names = {n for _, n in sets[0]}
    # a points-only run plans no line metric, but every gated point metric and the status
    assert "line_precision" not in names and {"point_precision", "point_recall", "status", "ate_rmse_m"} <= names
    # not comparable -> skipped with its reason; the missing precision is skipped, not absent
    root = ET.fromstring(junit_xml(*nights[2], GATE))
    skipped = {
        c.get("name"): c.find("skipped") for c in root.iter("testcase") if c.get("classname") == "s.m/points.clear"
    }
    assert "0 drives with the metric" in skipped["point_precision"].get("message")  # the baseline had it
    assert "not measured" in skipped["point_recall"].get("message")  # neither side: still a case
    unjudged = ET.fromstring(junit_xml(*nights[3], GATE))
    assert all(
        c.find("skipped") is not None and "no baseline" in c.find("skipped").get("message")
        for c in unjudged.iter("testcase")
    )


def test_junit_times_are_the_cells_wall_time_and_never_a_fake_zero():
    rec = _record(wall=2.0)
    root = ET.fromstring(junit_xml(rec, compare(rec, _record(), GATE), GATE))
    by_class: dict[str, float] = {}
    for c in root.iter("testcase"):
        if c.get("time") is not None:
            by_class[c.get("classname")] = by_class.get(c.get("classname"), 0.0) + float(c.get("time"))
    # 10 drives x 2 s: a class's cases share its cell's wall time (within the 3-decimal rounding)
    assert by_class["s.m/points.clear"] == pytest.approx(20.0, abs=0.05)
    assert by_class["s.m/points.all"] == pytest.approx(20.0, abs=0.05)
    share = next(c for c in root.iter("testcase") if c.get("name") == "comparable_share")
    assert share.get("time") is None  # a record-level case has no unit: no time, not time="0"
    assert root.find("testsuite").get("time") == "30.000"
    untimed = _record()
    for r in untimed["runs"]:
        del r["wall_s"]
    old = ET.fromstring(junit_xml(untimed, [], GATE))
    assert all(c.get("time") is None for c in old.iter("testcase"))


def test_merge_repeats_sums_the_reruns_wall_time():
    results = [
        {"method": "p/points", "condition": "c", "sequence": "s", "key": "k", "ok": True, "metrics": {}, "wall_s": w}
        for w in (1.5, 2.5, 3.0)
    ]
    (run,) = merge_repeats(results)
    assert run["wall_s"] == pytest.approx(7.0)


def test_junit_properties_carry_commit_dirty_flag_and_overrides():
    rec = {**_record(), "run_id": "r1", "git_commit": "abc123", "git_dirty": True, "overrides": ["orb:x=1"]}
    props = {p.get("name"): p.get("value") for p in ET.fromstring(junit_xml(rec, [], GATE)).iter("property")}
    assert props["git_commit"] == "abc123" and props["git_dirty"] == "true" and props["overrides"] == "orb:x=1"
    props = {p.get("name"): p.get("value") for p in ET.fromstring(junit_xml(_record(), [], GATE)).iter("property")}
    assert props["git_commit"] == "" and props["git_dirty"] == ""  # unknown: empty, never "None"


# The rules of Jenkins' junit-10.xsd (xunit-plugin) the file must keep: allowed children and
# attributes per element, required attributes, and the SUREFIRE_TIME pattern of suite times.
XSD_CHILDREN = {
    "testsuites": {"testsuite"},
    "testsuite": {"testsuite", "properties", "testcase", "system-out", "system-err"},
    "properties": {"property"},
    "property": set(),
    "testcase": {"skipped", "error", "failure", "system-out", "system-err"},
    "skipped": set(),
    "failure": set(),
    "error": set(),
    "system-out": set(),
    "system-err": set(),
}
XSD_ATTRS = {
    "testsuites": ({"name", "time", "tests", "failures", "errors"}, set()),
    "testsuite": (
        {"name", "tests", "failures", "errors", "group", "time", "skipped", "timestamp", "hostname", "id"}
        | {"package", "file", "log", "url"},
        {"name", "tests", "failures", "errors"},
    ),
    "property": ({"name", "value"}, {"name", "value"}),
    "testcase": ({"name", "time", "classname", "group"}, {"name"}),
    "skipped": ({"type", "message"}, set()),
    "failure": ({"type", "message"}, set()),
    "error": ({"type", "message"}, set()),
    "properties": (set(), set()),
    "system-out": (set(), set()),
    "system-err": (set(), set()),
}
SUREFIRE_TIME = re.compile(r"(([0-9]{0,3},)*[0-9]{3}|[0-9]{0,3})*(\.[0-9]*)?")


def check_junit10(el: ET.Element) -> None:
    allowed, required = XSD_ATTRS[el.tag]
    assert set(el.attrib) <= allowed, (el.tag, set(el.attrib) - allowed)
    assert required <= set(el.attrib), (el.tag, required - set(el.attrib))
    if el.tag in ("testsuites", "testsuite") and "time" in el.attrib:
        assert SUREFIRE_TIME.fullmatch(el.get("time")), el.get("time")
    for child in el:
        assert child.tag in XSD_CHILDREN[el.tag], (el.tag, child.tag)
        check_junit10(child)


def test_junit_is_valid_under_junit10_rules():
    base = _record()
    for rec, flags in ((_record(1.5, failed=("d0",)), None), (_record(), None), (_record(), [])):
        flags = compare(rec, base, GATE) if flags is None else flags
        root = ET.fromstring(junit_xml(rec, flags, GATE))
        assert root.tag == "testsuites"
        check_junit10(root)
        for c in root.iter("testcase"):
            assert c.get("time") is None or re.fullmatch(r"[0-9]+\.[0-9]{3}", c.get("time"))
    bad = ET.fromstring('<testsuites skipped="1"/>')  # the check itself refuses what the xsd does
    with pytest.raises(AssertionError):
        check_junit10(bad)


# ----------------------------------------------------------------------------- SQLite history

V0_SCHEMA = """
CREATE TABLE records(run_id TEXT PRIMARY KEY, created TEXT, git_commit TEXT, machine TEXT, suite TEXT,
                     baseline TEXT, record_json TEXT);
CREATE TABLE metrics(run_id TEXT, method TEXT, condition TEXT, sequence TEXT, metric TEXT, value REAL);
CREATE TABLE flags(run_id TEXT, method TEXT, condition TEXT, metric TEXT, mark TEXT, baseline_value REAL,
                   value REAL, delta REAL, ci_low REAL, ci_high REAL);
"""


def test_a_version_0_history_is_migrated_in_place(tmp_path):
    path = tmp_path / "h.sqlite"
    with sqlite3.connect(path) as conn:  # as main wrote it: no version, no units, no overrides
        conn.executescript(V0_SCHEMA)
        seeded = {"git_dirty": True, "overrides": ["orb:point_feature.max_keypoints=10"]}
        conn.execute("INSERT INTO records VALUES ('r0', '2025-01-01', 'c0', 'm', 's', 'b', ?)", (json.dumps(seeded),))
        conn.execute("INSERT INTO records VALUES ('r1', '2025-01-02', 'c1', 'm', 's', 'b', '{}')")
        conn.execute("INSERT INTO metrics VALUES ('r0', 'orb', 'clear', '*', 'ate_rmse_m', 0.5)")
        conn.execute("INSERT INTO flags VALUES ('r0', 'orb', 'clear', 'ate_rmse_m', 'regressed', 0.1, 0.5, 0.4, 0, 1)")
        assert conn.execute("PRAGMA user_version").fetchone()[0] == 0
    conn = open_history(path)
    assert conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION == 1
    rows = conn.execute("SELECT run_id, git_dirty, overrides, outcome FROM records ORDER BY run_id").fetchall()
    assert rows == [("r0", 1, json.dumps(seeded["overrides"]), "regressed"), ("r1", None, "[]", "unjudged")]
    assert conn.execute("SELECT unit FROM metrics").fetchall() == [("m",)]
    (p,) = metric_points(conn, "orb", "clear", "ate_rmse_m")
    assert p.run_id == "r0" and p.git_commit == "c0" and p.overrides == seeded["overrides"] and p.git_dirty
    conn.close()
    open_history(path).close()  # reopening a migrated file changes nothing
    with sqlite3.connect(path) as c:
        assert c.execute("SELECT COUNT(*) FROM records").fetchone()[0] == 2


def test_history_stores_units_overrides_outcome_and_reasons(tmp_path):
    conn = open_history(tmp_path / "h.sqlite")
    rec = {**_record(1.5), "run_id": "seeded", "overrides": ["orb:x=1"], "git_dirty": False}
    for r in rec["runs"][:6]:  # 4 paired drives: point_precision is not comparable, with a reason
        r["metrics"].pop("point_precision")
    flags = compare(rec, _record(), GATE)
    add_record(conn, rec, flags)
    assert conn.execute("SELECT overrides, outcome, git_dirty FROM records").fetchone() == (
        '["orb:x=1"]',
        "regressed",
        0,
    )
    units = dict(conn.execute("SELECT DISTINCT metric, unit FROM metrics"))
    assert units == {"ate_rmse_m": "m", "tracked_pct": "% of frames", "point_precision": "share"}
    reasons = conn.execute("SELECT metric, reason FROM flags WHERE mark = 'not comparable'").fetchall()
    assert ("point_precision", "4 drives: the both test cannot reach p <= 0.05") in reasons
    with sqlite3.connect(tmp_path / "new.sqlite") as c:
        c.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    with pytest.raises(Exception, match="schema version 2"):
        open_history(tmp_path / "new.sqlite")


def test_every_run_metric_has_a_unit_and_is_in_the_catalogue():
    m = copy.deepcopy(SAMPLE_RUN_METRICS)
    names = set(run_metrics(m, 2.0)) | {"fps_ratio", "cpu_ratio", "cpu_s_per_frame"}
    assert names == set(RUN_METRICS)
    assert all(metric_unit(n) for n in names)
    # a peer that exposes no detections has no detections metric (not a measured 0)
    m["matching"]["points"] = {"detections": None, "matches": None}
    assert "point_detections_per_pair" not in run_metrics(m, None)


# ----------------------------------------------------------------------------- dashboard


def test_nice_ticks_of_the_issue_cover_the_data():
    ticks = nice_ticks(0.02921, 0.2465)
    assert ticks[0] <= 0.02921 and ticks[-1] >= 0.2465  # was [0, 0.1, 0.2]: 0.2465 above the plot


finite = st.floats(min_value=-1e9, max_value=1e9, allow_nan=False, allow_infinity=False)


@settings(max_examples=400, deadline=None)
@given(st.lists(finite, min_size=1, max_size=20))
def test_nice_ticks_property(values):
    ticks = nice_ticks(min(values), max(values))
    assert 3 <= len(ticks) <= 8, ticks
    assert all(a < b for a, b in zip(ticks, ticks[1:])), ticks
    assert all(ticks[0] <= v <= ticks[-1] for v in values), (ticks, values)


def _ys(svg: str) -> list[float]:
    return [float(y) for y in re.findall(r'<circle cx="[^"]+" cy="([^"]+)"', svg)] + [
        float(y) for y in re.findall(r'<path class="overridden" d="M[^,]+,([^ ]+) ', svg)
    ]


def test_chart_points_inside_the_plot_with_hover_baseline_overrides_and_twins():
    pts = [ChartPoint(f"2025-01-0{i}", v, f"r{i}", f"c{i}abcdef", False) for i, v in enumerate([0.02921, 0.2465], 1)]
    seeded = ChartPoint("2025-01-03", 0.2, "r3", "c3", True, ("orb:x=1",))
    svg = str(line_chart({"a": pts + [seeded], "b": list(pts) + [seeded]}, "t", baselines={"a": 0.1}))
    ys = _ys(svg)
    assert len(ys) == 6 and all(TOP - 5.01 <= y <= H - BOTTOM + 0.01 for y in ys)  # (diamonds: top vertex)
    assert "run r1 | commit c1abcdef | 2025-01-01: 0.02921" in svg  # hover: run id, commit, value
    assert "commit c3 (dirty)" in svg and "overrides: orb:x=1" in svg
    assert svg.count('class="overridden"') == 2 and "run with overrides" in svg
    assert svg.count('class="baseline"') == 1 and 'stroke-dasharray="5 4"' in svg and ">baseline<" in svg
    assert "identical to a" in svg  # b == a: said, and its markers sit apart
    xs = re.findall(r'<circle cx="([^"]+)"', svg)
    assert len(set(xs)) == 4
    lines = re.findall(r"<polyline [^>]*>", svg)
    assert len(lines) == 2 and lines[0] != lines[1]


def test_dashboard_flags_show_reasons_and_records_overrides(tmp_path):
    from plvo_bench.html import dashboard as dash

    h = tmp_path / "h.sqlite"
    conn = open_history(h)
    base = {**_record(), "run_id": "r0", "created": "2025-01-01T00:00:00Z"}
    add_record(conn, base, [])
    rec = {**_record(1.5), "run_id": "r1", "created": "2025-01-02T00:00:00Z", "overrides": ["orb:x=1"]}
    for r in rec["runs"][:6]:  # 4 paired drives: the sign flip cannot reject -> not comparable, with a reason
        r["metrics"].pop("point_precision")
    rec["aggregate"], base["aggregate"] = aggregate(rec), aggregate(base)
    add_record(conn, base, [])
    add_record(conn, rec, compare(rec, base, GATE))
    conn.close()
    dash.dashboard(tmp_path / "site", history=h)
    html = (tmp_path / "site" / "index.html").read_text()
    rows = re.findall(r'flag-not-comparable">[^<]*</td>(.*?)</tr>', html, re.S)
    assert rows and all("cannot reach p" in row for row in rows)
    assert ">orb:x=1<" in html and ">regressed<" in html  # records table: overrides and outcome
    assert 'class="overridden"' in html and 'class="baseline"' in html
    assert "ate_rmse_m (m)" in html  # the unit on the axis
