"""JUnit XML of a nightly gate run: what CI systems (Jenkins, GitLab, GitHub reporters) read.

One ``<testcase>`` per (method, condition, metric): ``<failure>`` for ``regressed`` and
``new failure``, ``<skipped>`` for ``not comparable`` (and for every metric when no
baseline was compared), a pass otherwise (``ok``, ``improved``, ``fixed``; the mark is in
``system-out``).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

from .gate import GATING_MARKS


def _num(v) -> str:
    return "-" if v is None else f"{v:.6g}"


def _case(parent: ET.Element, suite: str, f: dict) -> str:
    case = ET.SubElement(
        parent, "testcase", classname=f"{suite}.{f['method']}.{f['condition']}", name=f["metric"], time="0"
    )
    text = (
        f"{f['mark']}: baseline {_num(f.get('baseline_value'))} -> {_num(f.get('value'))} "
        f"(change {_num(f.get('delta'))}, CI [{_num(f.get('ci_low'))}, {_num(f.get('ci_high'))}]"
        + (f", p {_num(f['p_adjusted'])} adjusted ({f.get('multiplicity')})" if "p_adjusted" in f else "")
        + (f"; {f['reason']}" if f.get("reason") else "")
        + ")"
    )
    if f["mark"] in GATING_MARKS:
        ET.SubElement(case, "failure", message=text, type=f["mark"]).text = text
        return "failure"
    if f["mark"] == "not comparable":
        ET.SubElement(case, "skipped", message=f"not comparable: {f.get('reason', '')}")
        return "skipped"
    ET.SubElement(case, "system-out").text = text
    return "pass"


def _unjudged(record: dict) -> list[dict]:
    """Without a baseline every aggregate metric is a skipped case (visible, not passing)."""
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


def junit_xml(record: dict, flags: list[dict]) -> str:
    suite = record.get("suite", "suite")
    root = ET.Element("testsuites", name="plvo-bench nightly")
    ts = ET.SubElement(
        root,
        "testsuite",
        name=f"nightly.{suite}",
        timestamp=record.get("created", ""),
        hostname=(record.get("machine") or {}).get("hostname", ""),
    )
    props = ET.SubElement(ts, "properties")
    for k in ("run_id", "git_commit", "baseline", "suite_file"):
        ET.SubElement(props, "property", name=k, value=str(record.get(k)))
    outcomes = [_case(ts, suite, f) for f in (flags or _unjudged(record))]
    counts = {k: str(outcomes.count(k)) for k in ("failure", "skipped")}
    for el in (root, ts):
        el.set("tests", str(len(outcomes)))
        el.set("failures", counts["failure"])
        el.set("errors", "0")
    ts.set("skipped", counts["skipped"])
    ET.indent(root)
    return '<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"
