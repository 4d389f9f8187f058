"""The benchmark report's tables, computed from run dirs' ``metrics.json`` (no plotting, no writing).

Tables
    * Table I (paper Table I): ATE RMSE (m) with points / lines / both, one row per
      condition and method;
    * Table II (paper Table II): D / M / M/D % per method and condition, for points and lines,
      plus GT precision and recall (``plvo_bench.eval.matching``). Counts come from the
      method's ``both`` run of that condition, else from its ``points`` (``lines``) run;
    * Table III: ATE and RPE per method, mode and condition, with % frames tracked and FPS;
    * Table IV: stereo lines per run with lines: stereo line-match ratio (triangulated /
      detected left lines) and 3D triangulation error against the GT 3D lines.

Runs of external peers whose registered peer has a ``report_note`` carry that note
(ORB-SLAM3: its vocabulary is not the stock ORBvoc.txt; :mod:`plvo_bench.vo.peers`).

Missing cells are '-'. Runs are grouped by the condition recorded in their run.json. A run
is the dict :func:`load_run` returns (plots and ``report_note`` functions read its keys).
:class:`Report` gives ``report.md`` and ``report.json``; ``plvo-bench report``
(:mod:`plvo_bench.harness.report`) draws the figures and writes the files.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import jsonable
from ..errors import PlvoError
from ..paths import relative_path
from ..scenario import ALL_KINDS as CONDITION_KINDS  # every kind, in display order
from ..vo.methods import MODES, MethodError, MethodsConfig, find_method
from ..vo.peers import peer_of
from .markdown import md_cell

DASH = "-"


class ReportError(PlvoError):
    pass


@dataclass(frozen=True)
class ReportTable:
    markdown: str
    data: Any  # the table's part of report.json (a dict, or a list of rows)


@dataclass(frozen=True)
class ReportTables:
    rmse: ReportTable  # Table I
    matches: ReportTable  # Table II
    trajectory: ReportTable  # Table III
    stereo_lines: ReportTable  # Table IV (no rows: not printed)


def _read_metrics(path: Path) -> dict:
    if not path.is_file():
        raise ReportError(f"{path}: missing (expected a JSON file written by 'plvo-bench run')")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ReportError(f"{path}: not valid JSON ({e})") from e
    if not isinstance(data, dict):
        raise ReportError(f"{path}: expected a JSON object, got {type(data).__name__}")
    return data


def load_run(run_dir: str | Path) -> dict:
    """A run dir's metrics.json with the keys the tables group by (``label``: the method,
    ``[gt mask]`` appended for runs with the GT mask, ``[external]`` for a trajectory scored
    from an outside system's file, see plvo_bench.runs.external)."""
    d = Path(run_dir)
    if not d.is_dir():
        raise ReportError(f"{d}: run directory not found")
    m = _read_metrics(d / "metrics.json")
    for key in ("method", "mode", "mask", "condition", "trajectory", "matching"):
        if key not in m:
            raise ReportError(f"{d / 'metrics.json'}: key '{key}' missing (rerun 'plvo-bench eval')")
    label = (
        m["method"] + (" [gt mask]" if m["mask"] == "gt" else "") + (" [external]" if m.get("external") is True else "")
    )
    return {
        "dir": d,
        "metrics": m,
        "method": m["method"],
        "mode": m["mode"],
        "mask": m["mask"],
        "condition": m["condition"],
        "label": label,
    }


def index_runs(runs: list[dict]) -> dict[tuple[str, str, str], dict]:
    idx: dict[tuple[str, str, str], dict] = {}
    for r in runs:
        k = (r["label"], r["mode"], r["condition"])
        if k in idx:
            raise ReportError(
                f"two runs of {k[0]} / {k[1]} / {k[2]}: {idx[k]['dir']} and {r['dir']}; "
                "report one run per method, mode and condition"
            )
        idx[k] = r
    return idx


def conditions(runs: list[dict]) -> list[str]:
    names = {r["condition"] for r in runs}
    known = [c for c in CONDITION_KINDS if c in names]
    return known + sorted(names - set(known))


def labels(runs: list[dict]) -> list[str]:
    return sorted({r["label"] for r in runs})


def _f(v: Any, fmt: str) -> str:
    return DASH if v is None or (isinstance(v, float) and not np.isfinite(v)) else format(v, fmt)


def _pct(v: Any) -> str:
    return DASH if v is None else f"{100.0 * v:.1f}"


def _md(header: list[str], rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(map(md_cell, header)) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(map(md_cell, r)) + " |" for r in rows]
    return "\n".join(out)


# ----------------------------------------------------------------------------- tables


def _tracked(r: dict | None) -> float | None:
    return None if r is None else (r["metrics"].get("tracking") or {}).get("frames_tracked_pct")


def _ate_cell(ate: float | None, tracked: float | None) -> str:
    """ATE with the tracked share beside it: a run that lost track can show the lower ATE
    (it coasts through the hard stretch; eval/ranking.py), so an ATE is never read without it."""
    if ate is None:
        return DASH
    return _f(ate, ".4f") + ("" if tracked is None else f" ({tracked:.1f} %)")


def _rmse_cells(runs: list[dict]):
    """(condition, label, {mode: run or None}) of every row of Table I."""
    idx = index_runs(runs)
    for c in conditions(runs):
        for lab in labels(runs):
            by_mode = {mode: idx.get((lab, mode, c)) for mode in MODES}
            if any(r is not None for r in by_mode.values()):
                yield c, lab, by_mode


def table_rmse(runs: list[dict]) -> ReportTable:
    """Table I: ATE RMSE per condition and method, a column per mode, each with its tracked
    share beside it (``data``: the ATEs; :func:`table_rmse_tracked`: the shares)."""
    data: dict = {}
    rows = []
    for c, lab, by_mode in _rmse_cells(runs):
        cells = {m: None if r is None else r["metrics"]["trajectory"]["ate"]["rmse"] for m, r in by_mode.items()}
        data.setdefault(c, {})[lab] = cells
        rows.append([c, lab] + [_ate_cell(cells[m], _tracked(by_mode[m])) for m in MODES])
    header = ["Condition", "Method", "Points (tracked %)", "Lines (tracked %)", "Both (tracked %)"]
    return ReportTable(_md(header, rows), data)


def table_rmse_tracked(runs: list[dict]) -> dict:
    """Table I's tracked shares, shaped like its ATEs (report.json ``table_rmse_tracked``)."""
    out: dict = {}
    for c, lab, by_mode in _rmse_cells(runs):
        out.setdefault(c, {})[lab] = {m: _tracked(r) for m, r in by_mode.items()}
    return out


def _match_source(idx: dict[tuple[str, str, str], dict], lab: str, cond: str, feature: str) -> dict | None:
    mode = "points" if feature == "points" else "lines"
    return idx.get((lab, "both", cond)) or idx.get((lab, mode, cond))


def table_matches(runs: list[dict]) -> ReportTable:
    """Table II: D / M / M/D % and GT precision / recall per method, feature and condition."""
    idx = index_runs(runs)
    conds = conditions(runs)
    data: dict = {}
    rows = []
    stats = (
        ("D", "detections", lambda v: _f(v, "d")),
        ("M", "matches", lambda v: _f(v, "d")),
        ("%", "match_ratio_pct", lambda v: _f(v, ".1f")),
        ("precision %", "precision", _pct),
        ("recall %", "recall", _pct),
    )
    # Lines also over the GT lines visible in the condition (runs without contrast: '-').
    line_stats = stats + (("recall visible %", "recall_visible", _pct),)
    for lab in labels(runs):
        for feature in ("points", "lines"):
            per_cond: dict[str, Any] = {}
            for c in conds:
                r = _match_source(idx, lab, c, feature)
                per_cond[c] = None if r is None else r["metrics"]["matching"][feature]
            if all(v is None for v in per_cond.values()):
                continue
            data.setdefault(lab, {})[feature] = per_cond
            for name, key, fmt in line_stats if feature == "lines" else stats:
                rows.append(
                    [lab, feature, name] + [DASH if per_cond[c] is None else fmt(per_cond[c].get(key)) for c in conds]
                )
    return ReportTable(_md(["Method", "Features", "", *conds], rows), data)


def table_trajectory(runs: list[dict]) -> ReportTable:
    """Table III: ATE / RPE / tracked / FPS per run."""
    rows, data = [], []
    order = {m: i for i, m in enumerate(MODES)}
    conds = conditions(runs)
    for r in sorted(runs, key=lambda r: (r["label"], order.get(r["mode"], 9), conds.index(r["condition"]))):
        m = r["metrics"]
        t = m["trajectory"]
        ate, rf = t["ate"], t.get("rpe_frame", {})
        rd = t.get("rpe_distance", {}) or {}
        d10 = rd.get("10m") or {}
        row = {
            "method": r["label"],
            "mode": r["mode"],
            "condition": r["condition"],
            "align": t.get("align"),
            "ate_rmse": ate["rmse"],
            "ate_mean": ate["mean"],
            "ate_max": ate["max"],
            "rpe_trans_m": (rf.get("trans_m") or {}).get("mean"),
            "rpe_rot_deg": (rf.get("rot_deg") or {}).get("mean"),
            "rpe10_trans_pct": d10.get("trans_pct"),
            "rpe10_rot_deg_100m": d10.get("rot_deg_per_100m"),
            "tracked_pct": m.get("tracking", {}).get("frames_tracked_pct"),
            "fps": m.get("timing", {}).get("fps"),
        }
        data.append(row)
        rows.append(
            [
                row["method"],
                row["mode"],
                row["condition"],
                str(row["align"]),
                _f(row["ate_rmse"], ".4f"),
                _f(row["ate_mean"], ".4f"),
                _f(row["ate_max"], ".4f"),
                _f(row["rpe_trans_m"], ".4f"),
                _f(row["rpe_rot_deg"], ".3f"),
                _f(row["rpe10_trans_pct"], ".2f"),
                _f(row["rpe10_rot_deg_100m"], ".2f"),
                _f(row["tracked_pct"], ".1f"),
                _f(row["fps"], ".1f"),
            ]
        )
    header = [
        "Method",
        "Mode",
        "Condition",
        "Align",
        "ATE RMSE (m)",
        "ATE mean (m)",
        "ATE max (m)",
        "RPE/frame t (m)",
        "RPE/frame r (deg)",
        "RPE 10 m t (%)",
        "RPE 10 m r (deg/100 m)",
        "tracked (%)",
        "FPS",
    ]
    return ReportTable(_md(header, rows), data)


def table_stereo_lines(runs: list[dict]) -> ReportTable:
    """Table IV: stereo line ratio and 3D error per run with lines."""
    rows, data = [], []
    order = {m: i for i, m in enumerate(MODES)}
    conds = conditions(runs)
    for r in sorted(runs, key=lambda r: (r["label"], order.get(r["mode"], 9), conds.index(r["condition"]))):
        st = r["metrics"].get("stereo_lines")
        # points-only runs (and runs evaluated before this table existed) have no stereo lines
        if r["mode"] == "points" or not st or not st.get("n_left"):
            continue
        row = {"method": r["label"], "mode": r["mode"], "condition": r["condition"], **st}
        data.append(row)
        ratio = st.get("stereo_ratio")
        rows.append(
            [
                row["method"],
                row["mode"],
                row["condition"],
                _f(st["n_left"], "d"),
                _f(st["n_stereo"], "d"),
                DASH if ratio is None else f"{100.0 * ratio:.1f}",
                _f(st.get("n_eval_lines"), "d"),
                _f(st.get("err_median_m"), ".3f"),
                _f(st.get("err_mean_m"), ".3f"),
                _f(st.get("err_below_10cm_pct"), ".1f"),
            ]
        )
    header = [
        "Method",
        "Mode",
        "Condition",
        "left lines",
        "stereo lines",
        "stereo ratio (%)",
        "GT-evaluated",
        "3D err median (m)",
        "3D err mean (m)",
        "err <= 10 cm (%)",
    ]
    return ReportTable(_md(header, rows), data)


def peer_notes(runs: list[dict], methods: MethodsConfig | None = None) -> list[str]:
    """Notes a report must carry for runs of external peers with a ``report_note`` (e.g.
    ORB-SLAM3: its vocabulary is not the stock one), one per distinct text. Method names
    resolve through ``methods`` (a command's ``--config``) or the registry."""
    notes = []
    for r in runs:
        n = _report_note(r, methods)
        if n and n not in notes:
            notes.append(n)
    return notes


def _report_note(run: dict, methods: MethodsConfig | None) -> str | None:
    try:
        spec = methods.spec(run["method"]) if methods is not None else find_method(run["method"])
        peer = peer_of(spec)
    except MethodError:  # a run of a method this install does not define: nothing to add
        return None
    if peer is None or peer.report_note is None:
        return None
    return peer.report_note(run)


def report_tables(runs: list[dict]) -> ReportTables:
    """Tables I-IV of ``runs``; two runs of one method, mode and condition are an error."""
    return ReportTables(table_rmse(runs), table_matches(runs), table_trajectory(runs), table_stereo_lines(runs))


# ----------------------------------------------------------------------------- report


@dataclass
class Report:
    """The report of ``runs``: its tables, figure file names (beside report.md) and notes."""

    runs: list[dict]
    tables: ReportTables
    figures: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def markdown(self) -> str:
        """report.md's text."""
        t = self.tables
        aligns = sorted({str(r["metrics"]["trajectory"].get("align")) for r in self.runs})
        lines = [
            "# plvo-bench report",
            "",
            f"{len(self.runs)} runs, conditions: {', '.join(conditions(self.runs))}; trajectory alignment: "
            f"{', '.join(aligns)} (none = estimate starts at the GT pose, nothing fitted).",
            "",
            "## Table I: ATE RMSE (m) with points / lines / both",
            "",
            "Each ATE with the share of frames tracked: lost frames count in the ATE (their pose is "
            "the VO's constant-velocity prediction), yet a run that lost track can still show the "
            "lower ATE, so compare ATEs only between runs that tracked alike.",
            "",
            t.rmse.markdown,
            "",
            "## Table II: detections (D), matches (M), M/D % and GT precision / recall",
            "",
            _matching_protocol(self.runs[0]["metrics"]["matching"].get("thresholds", {})),
            "",
            t.matches.markdown,
            "",
            "## Table III: ATE / RPE per method, mode and condition",
            "",
            t.trajectory.markdown,
            "",
        ]
        if t.stereo_lines.data:
            lines += [
                "## Table IV: stereo lines (left-right match ratio, 3D error vs GT 3D lines)",
                "",
                "Stereo ratio = left lines with a triangulated 3D line / detected left lines, summed "
                "over frames. 3D error: distance of each triangulated endpoint to the GT 3D line of "
                "the segment's GT id (left camera frame), over lines with a GT id.",
                "",
                t.stereo_lines.markdown,
                "",
            ]
        if self.figures:
            lines += ["## Figures", ""] + [f"![{Path(n).stem}]({n})" for n in self.figures] + [""]
        if self.notes:
            lines += ["## Notes", ""] + [f"- {n}" for n in self.notes] + [""]
        return "\n".join(lines)

    def to_json(self, root: str | Path | None = None) -> dict:
        """report.json's content (read by the dashboard: keep the keys); ``root``: the folder
        report.json goes to, which each run's ``dir`` is recorded relative to."""
        return {
            "runs": [
                {"dir": relative_path(r["dir"], root) if root is not None else str(r["dir"]), **jsonable(r["metrics"])}
                for r in self.runs
            ],
            "table_rmse": self.tables.rmse.data,
            "table_rmse_tracked": table_rmse_tracked(self.runs),
            "table_matches": self.tables.matches.data,
            "table_trajectory": self.tables.trajectory.data,
            "table_stereo_lines": self.tables.stereo_lines.data,
            "figures": list(self.figures),
            "notes": list(self.notes),
        }


def _matching_protocol(thr: dict) -> str:
    return (
        "Summed over all frame pairs. Points: correct when the GT reprojection lands within "
        f"{thr.get('point_px', '-')} px; lines: correct when both segments carry the same GT line id "
        f"(endpoints within {thr.get('line_px', '-')} px, angle within {thr.get('line_deg', '-')} deg, "
        f"overlap >= {thr.get('line_overlap', '-')}). Recall visible: line recall over the GT lines "
        "visible in both images of the pair in that condition (Michelson contrast across the "
        f"line >= {thr.get('line_visible_contrast', '-')}, plvo_bench.gt.visibility); '-' where the "
        "sequence stores no line contrast."
    )
