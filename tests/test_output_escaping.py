"""What a user config or a hand-edited record puts into the outputs stays data: a leaderboard
label cannot break or script the Markdown, a control character cannot make junit.xml
ill-formed (refused in names, replaced in free text)."""

from __future__ import annotations

import copy
import json
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from plvo_bench.eval.junit import JunitError, junit_xml
from plvo_bench.eval.leaderboard_md import to_markdown
from plvo_bench.eval.markdown import md_cell

ROOT = Path(__file__).resolve().parents[1]
HOSTILE = "evil | row\n# Heading\r<script>alert(1)</script> & co"


def test_md_cell_is_one_inert_line():
    cell = md_cell(HOSTILE)
    assert "\n" not in cell and "\r" not in cell
    assert "<script>" not in cell and "&lt;script&gt;" in cell and "&amp; co" in cell
    assert cell.replace("\\|", "").count("|") == 0  # every pipe escaped


def test_a_hostile_leaderboard_label_keeps_the_table():
    data = json.loads((ROOT / "results" / "default" / "leaderboard.json").read_text())
    res = data["points"]["results"]
    first = next(iter(res))
    data["points"]["results"] = {HOSTILE: res[first], **{k: v for k, v in res.items() if k != first}}
    md = to_markdown(data)
    assert "<script>" not in md
    assert not any(line.startswith("# Heading") for line in md.splitlines())
    row = next(line for line in md.splitlines() if line.startswith("| evil"))
    header = next(line for line in md.splitlines() if line.startswith("| matcher |"))
    unescaped = lambda s: s.replace("\\|", "").count("|")  # noqa: E731
    assert unescaped(row) == unescaped(header)  # the same number of cells as the header


def _record_and_flags():
    rec = {
        "suite": "s",
        "run_id": "r",
        "git_commit": None,
        "created": "2026-01-01T00:00:00Z",
        "machine": {"hostname": "h\x01"},
    }
    flags = [
        {"method": "m/both", "condition": "clear", "metric": "ate_rmse_m", "mark": "not comparable", "reason": "x\x02y"}
    ]
    return rec, flags


def test_junit_replaces_control_characters_in_text_and_writes_no_none():
    rec, flags = _record_and_flags()
    root = ET.fromstring(junit_xml(rec, flags))  # well-formed
    assert root.find(".//skipped").get("message") == "not comparable: x\ufffdy"
    props = {p.get("name"): p.get("value") for p in root.iter("property")}
    assert props["git_commit"] == ""  # absent, not the string "None"


@pytest.mark.parametrize("field", ["method", "condition", "metric"])
def test_junit_refuses_a_name_xml_cannot_hold(field):
    rec, flags = _record_and_flags()
    bad = copy.deepcopy(flags)
    bad[0][field] += "\x1b"
    with pytest.raises(JunitError, match="U\\+001B"):
        junit_xml(rec, bad)
