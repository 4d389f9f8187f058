"""``leaderboard.md``: the markdown tables of a leaderboard JSON dict (pure formatting).

The dict is the one ``plvo-bench leaderboard`` writes to ``leaderboard.json`` (cells from
:meth:`plvo_bench.eval.leaderboard.MatcherScores.summary`).
"""

from __future__ import annotations

from ..gt.visibility import VISIBLE_CONTRAST
from .line_errors import KINDS
from .markdown import md_cell


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100.0 * x:.1f}"


def _ci(x: float | None, ci: list[float] | None) -> str:
    """'12.3 [10.1, 14.0]' (percent), '-' where undefined; no brackets without a CI."""
    if x is None:
        return "-"
    return _pct(x) + ("" if not ci else f" [{_pct(ci[0])}, {_pct(ci[1])}]")


def _ap_cell(c: dict) -> str:
    return f"AP {_pct(c.get('ap'))} · P {_pct(c['precision'])} / R {_pct(c['recall'])} (M {c['M']})"


def _header(cols: list[str]) -> list[str]:
    return ["| matcher | " + " | ".join(map(md_cell, cols)) + " |", "|---|" + "---|" * len(cols)]


def _ms(t: float | None) -> str:
    """An external matches file carries no timing: '-' rather than an invented number."""
    return "-" if t is None else f"{t:.1f} ms"


def _table(data: dict, kind: str) -> list[str]:
    cols, res = data["conditions"], data[kind]["results"]
    out = _header(cols)
    for label, per in res.items():
        out.append(f"| {md_cell(label)} | " + " | ".join(_ap_cell(per[c]) for c in cols) + " |")
    out += ["", "Detections D (mean per image) / median matcher time per pair (ms):", "", *_header(cols)]
    for label, per in res.items():
        cells = ["-" if per[c]["D"] is None else f"D {per[c]['D']:.0f} / {_ms(per[c]['time_ms_median'])}" for c in cols]
        out.append(f"| {md_cell(label)} | " + " | ".join(cells) + " |")
    return out


def _ap_table(res: dict, cols: list[str], what: str) -> list[str]:
    """AP % with its 95 % CI over pairs; '-' with the reason where a cell has none."""
    out = [f"Average precision % [95 % CI over pairs] {what}:", "", *_header(cols)]
    notes: set[str] = set()
    for label, per in res.items():
        cells = [_ci(per[c].get("ap"), per[c].get("ap_ci")) for c in cols]
        out.append(f"| {md_cell(label)} | " + " | ".join(cells) + " |")
        notes |= {f"{label}: {per[c]['ap_note']}" for c in cols if per[c].get("ap_note")}
    return out + (["", "'-': " + "; ".join(sorted(notes)) + "."] if notes else []) + [""]


def _pose_table(res: dict, cols: list[str], data: dict) -> list[str]:
    """Relative-pose AUC @5/10/20 deg of the point matchers (estimator stated); none for a
    leaderboard written before pose AUC was measured."""
    proto = data.get("protocol", {})
    if "pose_estimator" not in proto:
        return []
    ths = "/".join(f"{t:g}" for t in proto.get("pose_auc_deg", []))
    out = [
        f"Relative-pose AUC @{ths} deg % (pairs evaluated; '-': no pair with a baseline). Estimator: "
        f"{data['protocol']['pose_estimator']}. {data['protocol']['pose_error']}:",
        "",
        *_header(cols),
    ]
    for label, per in res.items():
        cells = []
        for c in cols:
            a = per[c].get("pose_auc")
            cells.append("-" if not a else "/".join(_pct(v) for v in a.values()) + f" ({per[c]['pose_pairs']})")
        out.append(f"| {md_cell(label)} | " + " | ".join(cells) + " |")
    return out + [""]


def _cross_tables(data: dict) -> list[str]:
    """The cross-condition tracks: the same cells over (base frame i, other condition frame i + gap)."""
    cross = data.get("cross") or {}
    tracks = cross.get("tracks") or []
    if not tracks:
        return []
    cols = [t["name"] for t in tracks]
    out = [
        "## Cross-condition tracks",
        "",
        f"{cross['note']}. Track 'clear vs night +5': clear frame i against night frame i + 5. Pairs per track: "
        + ", ".join(f"{t['name']} {t['pairs']}" for t in tracks)
        + ".",
        "",
    ]
    for kind, title in (("points", "Point matchers"), ("lines", "Line matchers")):
        res = cross.get(kind) or {}
        if not res:
            continue
        out += [f"### {title}", "", *_header(cols)]
        for label, per in res.items():
            out.append(f"| {md_cell(label)} | " + " | ".join(_ap_cell(per[c]) for c in cols) + " |")
        out.append("")
        out += _ap_table(res, cols, "per track")
        if kind == "points":
            out += _pose_table(res, cols, data)
    return out


def _visible_table(data: dict) -> list[str]:
    """Line recall over all GT lines next to the recall over the lines visible in the condition."""
    cols, res = data["conditions"], data["lines"]["results"]
    thr = data["protocol"].get("line_visible_contrast", VISIBLE_CONTRAST)
    out = [
        "Line recall over all GT lines / over GT lines visible in both images of the pair "
        f"(Michelson contrast >= {thr:g} in that condition, plvo_bench.gt.visibility; "
        "'-' where the sequence stores no line contrast):",
        "",
        *_header(cols),
    ]
    for label, per in res.items():
        cells = [f"R {_pct(per[c]['recall'])} / R vis {_pct(per[c].get('recall_visible'))}" for c in cols]
        out.append(f"| {md_cell(label)} | " + " | ".join(cells) + " |")
    return out + [""]


def _wrong_kinds_table(data: dict) -> list[str]:
    """Wrong line matches sorted by kind (plvo_bench.eval.line_errors), where the cells have them."""
    cols, res = data["conditions"], data["lines"]["results"]
    if not any("wrong_kinds" in per[c] for per in res.values() for c in cols):
        return []
    out = [
        "Wrong line matches by kind, summed over pairs (plvo_bench.eval.line_errors): "
        + " / ".join(k.replace("_", "-") for k in KINDS)
        + ":",
        "",
        *_header(cols),
    ]
    for label, per in res.items():
        cells = [
            "/".join(str(per[c]["wrong_kinds"].get(k, 0)) for k in KINDS) if "wrong_kinds" in per[c] else "-"
            for c in cols
        ]
        out.append(f"| {md_cell(label)} | " + " | ".join(cells) + " |")
    return out + [""]


def _failed_lines(data: dict) -> list[str]:
    """Rows that failed (a plug-in raised or broke the interface): each with its reason."""
    failed = data.get("failed") or []  # absent in leaderboard files written before it existed
    if not failed:
        return []
    out = ["## Failed rows", "", "| matcher | kind | result |", "|---|---|---|"]
    for f in failed:
        out.append(f"| {md_cell(f['label'])} | {f['kind'] or '-'} | failed: {md_cell(f['reason'])} |")
    return out + [""]


def to_markdown(data: dict) -> str:
    lines = [
        "# Matcher leaderboard",
        "",
        f"Pairs of left frames (i, i+{data['gap']}), {data['pairs']} pairs in all; every matcher of a "
        "table sees the same detections of its feature/detector (all of them, no stereo gating); "
        f"moving objects masked (GT mask, dilated {data['mask_dilate_px']} px). "
        f"Points correct within {data['protocol']['point_px']:g} px of the GT reprojection; lines by GT "
        "line id. AP = average precision % over the matcher's score threshold (the headline; "
        f"{data['protocol'].get('ap', '')}), P = precision %, R = recall %, M = matches summed over pairs.",
        "",
    ]
    for kind, title in (("points", "Point matchers"), ("lines", "Line matchers")):
        lines += [f"## {title}", ""]
        res = data[kind]["results"]
        lines += _table(data, kind) if res else ["(no entry available)"]
        lines.append("")
        if res:
            lines += _ap_table(res, data["conditions"], "per condition")
            if kind == "points":
                lines += _pose_table(res, data["conditions"], data)
    if data["lines"]["results"]:
        lines += _visible_table(data)
        lines += _wrong_kinds_table(data)
    lines += _cross_tables(data)
    lines += _failed_lines(data)
    if data["skipped"]:
        lines += [
            "Skipped (not available in this install): "
            + ", ".join(f"{s['method']} ({s['kind']})" for s in data["skipped"]),
            "",
        ]
    seqs = ", ".join(f"{s['name']} ({s['pairs']} pairs)" for s in data["sequences"])
    lines += [f"Sequences: {seqs}.", ""]
    return "\n".join(lines)
