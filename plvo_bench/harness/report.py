"""Benchmark report from run dirs: report.md (paper-shaped tables), report.json, PNG plots.

Tables
    * Table I (paper Table I): ATE RMSE (m) with points / lines / both, one row per
      condition and method;
    * Table II (paper Table II): D / M / M/D % per method and condition, for points and lines,
      plus GT precision and recall (``plvo_bench.eval.matching``). Counts come from the
      method's ``both`` run of that condition, else from its ``points`` (``lines``) run;
    * Table III: ATE and RPE per method, mode and condition, with % frames tracked and FPS;
    * Table IV: stereo lines per run with lines: stereo line-match ratio (triangulated /
      detected left lines) and 3D triangulation error against the GT 3D lines.

Runs of methods whose data entry names a ``report_note`` carry that note (ORB-SLAM3: its
vocabulary is not the stock ORBvoc.txt).

Missing cells are '-'. Runs are grouped by the condition recorded in their run.json.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import jsonable, write_json
from ..errors import PlvoError
from ..eval.frames import frame_match_labels, ref_index
from ..scenario import CONDITION_KINDS
from ..vo.methods import MODES, MethodError, find_method, resolve
from ..vo.records import load_records
from . import run as hr

DASH = "-"


def load_run(run_dir: str | Path) -> dict:
    d = Path(run_dir)
    if not d.is_dir():
        raise hr.RunError(f"{d}: run directory not found")
    m = hr.read_json(d / "metrics.json")
    for key in ("method", "mode", "mask", "condition", "trajectory", "matching"):
        if key not in m:
            raise hr.RunError(f"{d / 'metrics.json'}: key '{key}' missing (rerun 'plvo-bench eval')")
    label = m["method"] + (" [gt mask]" if m["mask"] == "gt" else "")
    return {
        "dir": d,
        "metrics": m,
        "method": m["method"],
        "mode": m["mode"],
        "mask": m["mask"],
        "condition": m["condition"],
        "label": label,
    }


def _index(runs: list[dict]) -> dict[tuple[str, str, str], dict]:
    idx: dict[tuple[str, str, str], dict] = {}
    for r in runs:
        k = (r["label"], r["mode"], r["condition"])
        if k in idx:
            raise hr.RunError(
                f"two runs of {k[0]} / {k[1]} / {k[2]}: {idx[k]['dir']} and {r['dir']}; "
                "report one run per method, mode and condition"
            )
        idx[k] = r
    return idx


def _conditions(runs: list[dict]) -> list[str]:
    names = {r["condition"] for r in runs}
    known = [c for c in CONDITION_KINDS if c in names]
    return known + sorted(names - set(known))


def _labels(runs: list[dict]) -> list[str]:
    return sorted({r["label"] for r in runs})


def _f(v: Any, fmt: str) -> str:
    return DASH if v is None or (isinstance(v, float) and not np.isfinite(v)) else format(v, fmt)


def _pct(v: Any) -> str:
    return DASH if v is None else f"{100.0 * v:.1f}"


def _md(header: list[str], rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


# ----------------------------------------------------------------------------- tables


def table_rmse(runs: list[dict]) -> tuple[str, dict]:
    idx = _index(runs)
    data: dict = {}
    rows = []
    for c in _conditions(runs):
        for lab in _labels(runs):
            cells = {}
            for mode in MODES:
                r = idx.get((lab, mode, c))
                cells[mode] = None if r is None else r["metrics"]["trajectory"]["ate"]["rmse"]
            if all(v is None for v in cells.values()):
                continue
            data.setdefault(c, {})[lab] = cells
            rows.append([c, lab] + [_f(cells[m], ".4f") for m in MODES])
    return _md(["Condition", "Method", "Points", "Lines", "Both"], rows), data


def _match_source(idx, lab: str, cond: str, feature: str) -> dict | None:
    mode = "points" if feature == "points" else "lines"
    return idx.get((lab, "both", cond)) or idx.get((lab, mode, cond))


def table_matches(runs: list[dict]) -> tuple[str, dict]:
    idx = _index(runs)
    conds = _conditions(runs)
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
    for lab in _labels(runs):
        for feature in ("points", "lines"):
            per_cond = {}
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
    return _md(["Method", "Features", "", *conds], rows), data


def table_trajectory(runs: list[dict]) -> tuple[str, dict]:
    rows, data = [], []
    order = {m: i for i, m in enumerate(MODES)}
    conds = _conditions(runs)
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
    return _md(header, rows), data


def table_stereo_lines(runs: list[dict]) -> tuple[str, list[dict]]:
    rows, data = [], []
    order = {m: i for i, m in enumerate(MODES)}
    conds = _conditions(runs)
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
    return _md(header, rows), data


def peer_notes(runs: list[dict]) -> list[str]:
    """Notes a report must carry for methods whose data entry names a ``report_note``
    (e.g. ORB-SLAM3: its vocabulary is not the stock one), one per distinct text."""
    notes = []
    for r in runs:
        n = _report_note(r)
        if n and n not in notes:
            notes.append(n)
    return notes


def _report_note(run: dict) -> str | None:
    try:
        spec = find_method(run["method"])
    except MethodError:  # a run of a method this install does not define: nothing to add
        return None
    if spec.report_note is None:
        return None
    return resolve(spec.report_note, f"method '{spec.name}': key 'report_note'")(run)


# ----------------------------------------------------------------------------- plots


def _match_figure(r: dict, out: Path, frame: int | None) -> Path:
    # plots imports matplotlib (0.5 s): loaded when a report is drawn, not by --help
    from . import plots

    records = load_records(r["dir"])
    pairs = [rec for rec in records if rec.index > 0]
    if not pairs:
        raise hr.RunError(f"{r['dir']}: no frame pairs to draw")
    rec = pairs[len(pairs) // 2] if frame is None else next((p for p in pairs if p.index == frame), None)
    if rec is None:
        raise hr.RunError(f"{r['dir']}: no record for frame {frame}")
    seq = hr.open_sequence(r["metrics"]["sequence"])
    prev, cur = seq.frame(ref_index(rec)), seq.frame(rec.index)
    pl, ll = frame_match_labels(rec, prev, cur, seq.intrinsics)
    name = f"matches_{_slug(r['condition'])}_{_slug(r['label'])}_{rec.index:06d}.png"
    return plots.match_image(
        prev.left, cur.left, rec, pl, ll, out / name, f"{r['label']} {r['condition']} {ref_index(rec)}->{rec.index}"
    )


def _slug(s: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "-" for ch in s).strip("-")


def make_plots(runs: list[dict], out: Path, match_frame: int | None = None) -> tuple[list[Path], list[str]]:
    from . import plots  # matplotlib: see _match_figure

    files, notes = [], []
    for c in _conditions(runs):
        rc = [r for r in runs if r["condition"] == c]
        files.append(
            plots.trajectories_top_view(
                [dict(r, label=f"{r['label']} ({r['mode']})") for r in rc],
                out / f"trajectory_{_slug(c)}.png",
                f"Top view, {c}",
            )
        )
        files.append(
            plots.ape_over_time(
                [dict(r, label=f"{r['label']} ({r['mode']})") for r in rc],
                out / f"ape_time_{_slug(c)}.png",
                f"APE over time, {c}",
            )
        )
    files.append(
        plots.ape_boxplot(
            [dict(r, label=f"{r['label']} ({r['mode']})") for r in runs], out / "ape_box.png", "APE per condition"
        )
    )
    for lab in _labels(runs):
        for mode in MODES:
            rm = [r for r in runs if r["label"] == lab and r["mode"] == mode]
            if rm:
                files.append(
                    plots.counts_per_frame(
                        rm, out / f"counts_{_slug(lab)}_{mode}.png", f"Per-frame counts, {lab} ({mode})"
                    )
                )
    idx = _index(runs)
    for c in _conditions(runs):
        for lab in _labels(runs):
            r = idx.get((lab, "both", c)) or idx.get((lab, "points", c)) or idx.get((lab, "lines", c))
            if r is None:
                continue
            try:
                files.append(_match_figure(r, out, match_frame))
            except PlvoError as e:  # the sequence may have moved: say so in the report
                notes.append(f"match image for {lab} / {c} not drawn: {e}")
    return files, notes


# ----------------------------------------------------------------------------- report


def make_report(run_dirs: list[Path], out: Path, match_frame: int | None = None, with_plots: bool = True) -> Path:
    """Write ``out/report.md``, ``out/report.json`` and the PNG plots; returns report.md."""
    if not run_dirs:
        raise hr.RunError("report: no run directories given")
    runs = [load_run(d) for d in run_dirs]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t1, d1 = table_rmse(runs)
    t2, d2 = table_matches(runs)
    t3, d3 = table_trajectory(runs)
    t4, d4 = table_stereo_lines(runs)
    aligns = sorted({str(r["metrics"]["trajectory"].get("align")) for r in runs})
    files, notes = make_plots(runs, out, match_frame) if with_plots else ([], [])
    notes = peer_notes(runs) + notes
    thr = runs[0]["metrics"]["matching"].get("thresholds", {})
    lines = [
        "# plvo-bench report",
        "",
        f"{len(runs)} runs, conditions: {', '.join(_conditions(runs))}; trajectory alignment: "
        f"{', '.join(aligns)} (none = estimate starts at the GT pose, nothing fitted).",
        "",
        "## Table I: ATE RMSE (m) with points / lines / both",
        "",
        t1,
        "",
        "## Table II: detections (D), matches (M), M/D % and GT precision / recall",
        "",
        "Summed over all frame pairs. Points: correct when the GT reprojection lands within "
        f"{thr.get('point_px', '-')} px; lines: correct when both segments carry the same GT line id "
        f"(endpoints within {thr.get('line_px', '-')} px, angle within {thr.get('line_deg', '-')} deg, "
        f"overlap >= {thr.get('line_overlap', '-')}). Recall visible: line recall over the GT lines "
        "visible in both images of the pair in that condition (Michelson contrast across the "
        f"line >= {thr.get('line_visible_contrast', '-')}, plvo_bench.gt.visibility); '-' where the "
        "sequence stores no line contrast.",
        "",
        t2,
        "",
        "## Table III: ATE / RPE per method, mode and condition",
        "",
        t3,
        "",
    ]
    if d4:
        lines += [
            "## Table IV: stereo lines (left-right match ratio, 3D error vs GT 3D lines)",
            "",
            "Stereo ratio = left lines with a triangulated 3D line / detected left lines, summed "
            "over frames. 3D error: distance of each triangulated endpoint to the GT 3D line of "
            "the segment's GT id (left camera frame), over lines with a GT id.",
            "",
            t4,
            "",
        ]
    if files:
        lines += ["## Figures", ""] + [f"![{p.stem}]({p.name})" for p in files] + [""]
    if notes:
        lines += ["## Notes", ""] + [f"- {n}" for n in notes] + [""]
    report = {
        "runs": [{"dir": str(r["dir"]), **jsonable(r["metrics"])} for r in runs],
        "table_rmse": d1,
        "table_matches": d2,
        "table_trajectory": d3,
        "table_stereo_lines": d4,
        "figures": [p.name for p in files],
        "notes": notes,
    }
    write_json(out / "report.json", report, finite=True)
    md = out / "report.md"
    tmp = md.with_name(".report.md.tmp")
    tmp.write_text("\n".join(lines))
    os.replace(tmp, md)
    return md


def register(subparsers) -> None:
    p = subparsers.add_parser("report", help="tables and plots from run dirs")
    p.add_argument("runs", nargs="+", type=Path)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--frame", type=int, default=None, help="frame of the match images")
    p.set_defaults(func=lambda a: print(make_report(a.runs, a.out, match_frame=a.frame)))
