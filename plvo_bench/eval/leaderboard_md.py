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


def _header(cols: list[str]) -> list[str]:
    return ["| matcher | " + " | ".join(map(md_cell, cols)) + " |", "|---|" + "---|" * len(cols)]


def _table(data: dict, kind: str) -> list[str]:
    cols, res = data["conditions"], data[kind]["results"]
    out = _header(cols)
    for label, per in res.items():
        cells = [f"P {_pct(per[c]['precision'])} / R {_pct(per[c]['recall'])} (M {per[c]['M']})" for c in cols]
        out.append(f"| {md_cell(label)} | " + " | ".join(cells) + " |")
    out += ["", "Detections D (mean per image) / median matcher time per pair (ms):", "", *_header(cols)]
    for label, per in res.items():
        cells = [
            "-" if per[c]["D"] is None else f"D {per[c]['D']:.0f} / {per[c]['time_ms_median']:.1f} ms" for c in cols
        ]
        out.append(f"| {md_cell(label)} | " + " | ".join(cells) + " |")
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
        "line id. P = precision %, R = recall %, M = matches summed over pairs.",
        "",
    ]
    for kind, title in (("points", "Point matchers"), ("lines", "Line matchers")):
        lines += [f"## {title}", ""]
        lines += _table(data, kind) if data[kind]["results"] else ["(no entry available)"]
        lines.append("")
    if data["lines"]["results"]:
        lines += _visible_table(data)
        lines += _wrong_kinds_table(data)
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
