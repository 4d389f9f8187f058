"""JUnit XML of a nightly gate run: what CI systems (Jenkins, GitLab, GitHub reporters) read.

One ``<testcase>`` per (method, condition, metric): ``<failure>`` for ``regressed`` and
``new failure``, ``<skipped>`` for ``not comparable`` (and for every metric when no
baseline was compared), a pass otherwise (``ok``, ``improved``, ``fixed``; the mark is in
``system-out``).
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET

from ..errors import PlvoError
from .gate import GATING_MARKS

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


def _case(parent: ET.Element, suite: str, f: dict) -> str:
    method, cond, metric = (_name(k, f[k]) for k in ("method", "condition", "metric"))
    case = ET.SubElement(parent, "testcase", classname=f"{suite}.{method}.{cond}", name=metric, time="0")
    text = _text(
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
        ET.SubElement(case, "skipped", message=_text(f"not comparable: {f.get('reason', '')}"))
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
    suite = _name("suite", record.get("suite", "suite"))
    root = ET.Element("testsuites", name="plvo-bench nightly")
    ts = ET.SubElement(
        root,
        "testsuite",
        name=f"nightly.{suite}",
        timestamp=record.get("created", ""),
        hostname=_text((record.get("machine") or {}).get("hostname", "")),
    )
    props = ET.SubElement(ts, "properties")
    for k in ("run_id", "git_commit", "baseline", "suite_file"):
        v = record.get(k)  # an absent value is empty, never the string "None"
        ET.SubElement(props, "property", name=k, value="" if v is None else _text(v))
    outcomes = [_case(ts, suite, f) for f in (flags or _unjudged(record))]
    counts = {k: str(outcomes.count(k)) for k in ("failure", "skipped")}
    for el in (root, ts):
        el.set("tests", str(len(outcomes)))
        el.set("failures", counts["failure"])
        el.set("errors", "0")
    ts.set("skipped", counts["skipped"])
    ET.indent(root)
    return '<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"
