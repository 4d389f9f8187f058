"""A static HTML dashboard in one self-contained folder (``plvo-bench dashboard`` is its CLI,
:mod:`plvo_bench.harness.dashboard`).

``dashboard(out, report=DIR, leaderboard=DIR, history=FILE)`` writes into ``out``:

* ``index.html``: the regressions list (flags of the newest nightly record), one inline SVG
  history plot per metric and condition (a line per method, from the gate's SQLite history,
  :mod:`plvo_bench.eval.history`), the list of records;
* ``report.html``: from a ``report.json`` (``plvo-bench report`` / the main job): a table per
  condition with every method and mode (ATE / RPE / tracked / FPS, point and line match
  counts with GT precision / recall), Table I and Table II in long form, the match
  visualisations and plots the report wrote (copied into ``img/``); from a suite report
  (``plvo-bench suite run``): mean and 95 % CI over drives per condition and method;
* ``leaderboard.html``: from a ``leaderboard.json`` (:mod:`plvo_bench.eval.matcher_bench`),
  with its bar plot copied into ``img/``.

Every page inlines its CSS/JS and references only files of ``out``; a Content-Security-Policy
blocks any other fetch (:mod:`plvo_bench.html`). Tables sort in the page. Missing values read
'-'; so do the match columns of an external peer that records no matches (ORB-SLAM3 reports
tracked points, not matches: 0 there would read as a matcher that found nothing).
File names taken from a report (figures) must be plain names of files inside the report
folder and are written only under ``out`` (:func:`plvo_bench.paths.ensure_under`).
"""

from __future__ import annotations

import json
import shutil
import sqlite3
from pathlib import Path
from typing import Any

from ..atomic import atomic_path
from ..errors import PlvoError
from ..eval.history import HistoryError, latest_flags, latest_run_id, metric_points, metric_unit_of, open_history
from ..paths import check_writable_dir, ensure_under, is_safe_name, relative_path
from ..scenario import ALL_KINDS as CONDITION_KINDS  # every kind, in display order
from ..vo.methods import MODES, is_external
from .pages import DASH, Cell, Column, Table, num, render_page, slug, text, write_leaderboard_page
from .svg import ChartPoint, line_chart

IMG = "img"


class DashboardError(PlvoError):
    pass


# ----------------------------------------------------------------------------- inputs


def _json_file(path: str | Path, name: str, what: str) -> tuple[dict, Path]:
    """``path`` itself or ``path/name``; returns (data, folder holding the file)."""
    p = Path(path)
    f = p / name if p.is_dir() else p
    if not f.is_file():
        raise DashboardError(f"{f}: {what} not found (expected {name} or a folder holding it)")
    try:
        data = json.loads(f.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DashboardError(f"{f}: not valid JSON ({e})") from None
    if not isinstance(data, dict):
        raise DashboardError(f"{f}: expected a JSON object, got {type(data).__name__}")
    return data, f.parent


def _need(data: dict, key: str, typ: type, src: Path) -> Any:
    v = data.get(key)
    if not isinstance(v, typ):
        raise DashboardError(f"{src}: key '{key}': expected {typ.__name__}, got {type(v).__name__}")
    return v


def copy_asset(src_dir: Path, name: Any, out: Path, what: str) -> str | None:
    """Copy ``src_dir/name`` to ``out/img/name`` (atomic) and return the page's relative path;
    None when the file is absent. ``name`` comes from a JSON file: it must be one plain file
    name inside ``src_dir``, and the copy must land under ``out``."""
    if not (isinstance(name, str) and is_safe_name(name)):
        raise DashboardError(f"{src_dir}: {what} {name!r}: expected a plain file name in that folder")
    src = ensure_under(src_dir, src_dir / name, what)
    if not src.is_file():
        return None
    dst = ensure_under(out, out / IMG / name, what)
    with atomic_path(dst) as tmp:
        shutil.copyfile(src, tmp)
    return f"{IMG}/{name}"


def _conditions(names) -> list[str]:
    names = set(names)
    known = [c for c in CONDITION_KINDS if c in names]
    return known + sorted(names - set(known))


# ----------------------------------------------------------------------------- report tables


def _label_methods(report: dict) -> dict[str, str]:
    """Report label ('orb+lsd-lbd [gt mask]') -> method name, from the runs."""
    out = {}
    for r in report.get("runs", []):
        if isinstance(r, dict) and "method" in r:
            out[r["method"] + (" [gt mask]" if r.get("mask") == "gt" else "")] = r["method"]
    return out


def exposes_matches(method: str | None, per_cond: dict) -> bool:
    """False for an external peer that recorded no match at all: it reports none (ORB-SLAM3
    gives tracked-point counts only), so M / precision / recall are undefined, not 0."""
    if not is_external(method):
        return True
    return any(isinstance(s, dict) and (s.get("matches") or 0) > 0 for s in per_cond.values())


def _match_cells(s: dict | None, exposed: bool, lines: bool) -> list[Cell]:
    if s is None:
        return [Cell(DASH, None, "na")] * (6 if lines else 5)
    d = num(s.get("detections"), "d")
    if not exposed:
        return [d] + [Cell(DASH, None, "na")] * (5 if lines else 4)
    cells = [
        d,
        num(s.get("matches"), "d"),
        num(s.get("match_ratio_pct"), ".1f"),
        num(s.get("precision"), ".1f", 100.0),
        num(s.get("recall"), ".1f", 100.0),
    ]
    return cells + ([num(s.get("recall_visible"), ".1f", 100.0)] if lines else [])


def matches_table(report: dict) -> Table:
    cols = [
        Column("method", "method", num=False),
        Column("features", "features", num=False),
        Column("condition", "condition", num=False),
        Column("D", "D"),
        Column("M", "M"),
        Column("ratio", "M/D %"),
        Column("precision", "precision %"),
        Column("recall", "recall %"),
        Column("recall_visible", "recall visible %"),
    ]
    t = Table("matches", cols)
    methods = _label_methods(report)
    for label, feats in (report.get("table_matches") or {}).items():
        for feature, per_cond in (feats or {}).items():
            per_cond = per_cond or {}
            exposed = exposes_matches(methods.get(label), per_cond)
            for c in _conditions(per_cond):
                cells = _match_cells(per_cond.get(c), exposed, lines=True)
                if feature != "lines":
                    cells[-1] = Cell(DASH, None, "na")
                t.add(f"{slug(label)}.{feature}.{slug(c)}", [text(label), text(feature), text(c)] + cells)
    return t


def ate_table(report: dict) -> Table:
    t = Table(
        "ate",
        [Column("condition", "condition", num=False), Column("method", "method", num=False)]
        + [Column(f"ate_{m}", m) for m in MODES],
    )
    rmse = report.get("table_rmse") or {}
    for c in _conditions(rmse):
        for label, cells in (rmse[c] or {}).items():
            t.add(
                f"{slug(c)}.{slug(label)}", [text(c), text(label)] + [num((cells or {}).get(m), ".3f") for m in MODES]
            )
    return t


TRAJ_COLS = (
    ("ate_rmse", "ATE RMSE (m)", ".3f"),
    ("ate_mean", "ATE mean (m)", ".3f"),
    ("ate_max", "ATE max (m)", ".3f"),
    ("rpe_trans_m", "RPE/frame t (m)", ".4f"),
    ("rpe_rot_deg", "RPE/frame r (deg)", ".3f"),
    ("rpe10_trans_pct", "RPE 10 m t (%)", ".2f"),
    ("tracked_pct", "tracked %", ".1f"),
    ("fps", "FPS", ".1f"),
)


def condition_table(report: dict, cond: str) -> Table:
    """Every method and mode of one condition: trajectory metrics and both match summaries."""
    cols = [Column("method", "method", num=False), Column("mode", "mode", num=False)]
    cols += [Column(k, title) for k, title, _ in TRAJ_COLS]
    cols += [
        Column(f"{f}_{k}", f"{f} {title}")
        for f in ("points", "lines")
        for k, title in (("M", "M"), ("P", "P %"), ("R", "R %"))
    ]
    t = Table(f"cond-{slug(cond)}", cols)
    methods, tm = _label_methods(report), report.get("table_matches") or {}
    for row in report.get("table_trajectory") or []:
        if not isinstance(row, dict) or row.get("condition") != cond:
            continue
        label = row.get("method")
        cells = [text(label), text(row.get("mode"))] + [num(row.get(k), f) for k, _, f in TRAJ_COLS]
        for feature in ("points", "lines"):
            per_cond = (tm.get(label) or {}).get(feature) or {}
            s = _match_cells(per_cond.get(cond), exposes_matches(methods.get(label), per_cond), lines=False)
            cells += [s[1], s[3], s[4]]
        t.add(f"{slug(str(label))}.{slug(str(row.get('mode')))}", cells)
    return t


def suite_table(report: dict, src: Path) -> Table:
    table = _need(report, "table", dict, src)
    metrics = [m for m in report.get("metrics", []) if isinstance(m, str)]
    t = Table(
        "suite",
        [Column("condition", "condition", num=False), Column("method", "method", num=False)]
        + [Column(slug(m), m) for m in metrics]
        + [Column("drives", "drives")],
    )
    for c in _conditions(table):
        for method, per in (table[c] or {}).items():
            cis = [(per or {}).get(m) or {} for m in metrics]
            cells = [_ci_cell(ci) for ci in cis]
            t.add(
                f"{slug(c)}.{slug(method)}",
                [text(c), text(method)] + cells + [num(max((ci.get("n") or 0 for ci in cis), default=0), "d")],
            )
    return t


def _ci_cell(ci: dict) -> Cell:
    c = num(ci.get("mean"), ".3f")
    if c.value is None or ci.get("lo") is None or ci.get("hi") is None:
        return c
    return Cell(f"{c.text} [{ci['lo']:.3f}, {ci['hi']:.3f}]", c.value)


def _figures(report: dict, src: Path, out: Path) -> tuple[list[dict], list[dict]]:
    """(match visualisations, other plots) copied into out/img/."""
    gallery, plots = [], []
    for name in report.get("figures") or []:
        rel = copy_asset(src, name, out, "report figure")
        if rel is None:
            continue
        stem = Path(name).stem
        item = {"src": rel, "caption": stem.replace("_", " ")}
        (gallery if stem.startswith("matches_") else plots).append(item)
    return gallery, plots


def write_report_page(report_path: str | Path, out: Path, nav) -> Path:
    report, src = _json_file(report_path, "report.json", "report")
    suite = None
    if "suite" in report:
        suite = {"name": str(report["suite"]), "table": suite_table(report, src)}
    elif "table_trajectory" not in report:
        raise DashboardError(
            f"{src / 'report.json'}: key 'table_trajectory' (or 'suite'): expected a report.json "
            "written by 'plvo-bench report' or 'plvo-bench suite run'"
        )
    conds = _conditions({r.get("condition") for r in report.get("table_trajectory") or [] if isinstance(r, dict)})
    gallery, plots = _figures(report, src, out)
    return render_page(
        "report.html.j2",
        out / "report.html",
        page="report",
        title="Benchmark report",
        nav=nav,
        source=relative_path(src, out),  # from the page: the dashboard folder may be published
        suite=suite,
        per_condition=[(c, condition_table(report, c)) for c in conds],
        ate=ate_table(report) if report.get("table_rmse") else None,
        matches=matches_table(report) if report.get("table_matches") else None,
        gallery=gallery,
        plots=plots,
        notes=[str(n) for n in report.get("notes") or []],
    )


# ----------------------------------------------------------------------------- history


def _flags_table(flags: list[dict]) -> Table:
    cols = [
        Column("method", "method", num=False),
        Column("condition", "condition", num=False),
        Column("metric", "metric", num=False),
        Column("mark", "mark", num=False),
        Column("baseline", "baseline"),
        Column("value", "value"),
        Column("delta", "delta"),
        Column("ci_low", "CI low"),
        Column("ci_high", "CI high"),
        Column("reason", "reason", num=False),
    ]
    t = Table("flags", cols)
    order = {"regressed": 0, "new failure": 1, "not comparable": 2, "improved": 3, "fixed": 4}
    shown = [f for f in flags if f.get("mark") != "ok"]
    for i, f in enumerate(sorted(shown, key=lambda f: order.get(f.get("mark"), 9))):
        mark = f.get("mark")
        t.add(
            f"{i}.{slug(str(f.get('method')))}.{slug(str(f.get('metric')))}",
            [
                text(f.get("method")),
                text(f.get("condition")),
                text(f.get("metric")),
                Cell(str(mark), str(mark), f"text flag-{slug(str(mark))}"),
                num(f.get("baseline_value"), ".4g"),
                num(f.get("value"), ".4g"),
                num(f.get("delta"), "+.4g"),
                num(f.get("ci_low"), ".4g"),
                num(f.get("ci_high"), ".4g"),
                Cell(str(f["reason"]), str(f["reason"]), "text reason") if f.get("reason") else text(None),
            ],
        )
    return t


def _charts(conn, metric_rows: list[tuple[str, str, str]], flags: list[dict]) -> list[tuple[str, list]]:
    """One SVG per (metric, condition), a line per method; the dashed baseline of a method is
    the baseline value the newest record's gate compared it with (``flags``)."""
    by: dict[str, dict[str, list[str]]] = {}
    for metric, cond, method in metric_rows:
        by.setdefault(metric, {}).setdefault(cond, []).append(method)
    base = {
        (f.get("method"), f.get("condition"), f.get("metric")): f["baseline_value"]
        for f in flags
        if isinstance(f.get("baseline_value"), (int, float)) and f.get("mark") != "not comparable"
    }
    out = []
    for metric in sorted(by):
        unit = metric_unit_of(conn, metric)
        charts = []
        for cond in _conditions(by[metric]):
            methods = sorted(by[metric][cond])
            series = {m: [_chart_point(p) for p in metric_points(conn, m, cond, metric)] for m in methods}
            lines = {m: base[(m, cond, metric)] for m in methods if (m, cond, metric) in base}
            label = f"{metric} ({unit})" if unit else metric
            charts.append(line_chart(series, f"{metric}, {cond}", label, baselines=lines))
        out.append((metric, charts))
    return out


def _chart_point(p) -> ChartPoint:
    return ChartPoint(p.created, p.value, p.run_id, p.git_commit, p.git_dirty, tuple(p.overrides))


def _records_table(conn) -> Table:
    t = Table(
        "records",
        [
            Column("created", "created", num=False),
            Column("run_id", "run", num=False),
            Column("commit", "commit", num=False),
            Column("machine", "machine", num=False),
            Column("suite", "suite", num=False),
            Column("baseline", "baseline", num=False),
            Column("outcome", "outcome", num=False),
            Column("overrides", "overrides", num=False),
        ],
    )
    for run_id, created, commit, dirty, machine, suite, baseline, verdict, overrides in conn.execute(
        "SELECT run_id, created, git_commit, git_dirty, machine, suite, baseline, outcome, overrides "
        "FROM records ORDER BY created DESC"
    ):
        sets = " ".join(json.loads(overrides or "[]")) or None
        shown = None if commit is None else str(commit) + (" (dirty)" if dirty else "")
        t.add(
            slug(str(run_id)),
            [text(created), text(run_id), text(shown), text(machine), text(suite), text(baseline)]
            + [text(verdict), text(sets)],
        )
    return t


def history_context(path: str | Path, out: str | Path) -> dict:
    """The index page's history section; ``out``: the dashboard folder, which the database's
    path is shown relative to."""
    p = Path(path)
    if not p.is_file():  # open_history would create an empty file for a mistyped path
        raise DashboardError(f"{p}: --history: expected the SQLite history file written by 'plvo-bench nightly'")
    try:
        conn = open_history(p)
        rows = conn.execute(
            "SELECT DISTINCT metric, condition, method FROM metrics WHERE sequence = '*' "
            "ORDER BY metric, condition, method"
        ).fetchall()
        flags = latest_flags(conn)
        rid = latest_run_id(conn)
        latest = None
        if rid is not None:
            r = conn.execute(
                "SELECT created, git_commit, suite, baseline FROM records WHERE run_id = ?", (rid,)
            ).fetchone()
            latest = dict(zip(("created", "git_commit", "suite", "baseline"), r))
        ctx = {
            "path": relative_path(p, out),
            "n_records": conn.execute("SELECT COUNT(*) FROM records").fetchone()[0],
            "latest": latest,
            "flags": _flags_table(flags),
            "n_flagged": sum(1 for f in flags if f.get("mark") != "ok"),
            "charts": _charts(conn, rows, flags),
            "records": _records_table(conn),
        }
        conn.close()
    except (sqlite3.DatabaseError, ValueError) as e:
        raise DashboardError(f"{p}: --history: not a readable history database ({e})") from None
    except HistoryError as e:
        raise DashboardError(f"--history: {e}") from None
    return ctx


# ----------------------------------------------------------------------------- main


def dashboard(
    out: str | Path,
    *,
    report: str | Path | None = None,
    leaderboard: str | Path | None = None,
    history: str | Path | None = None,
) -> Path:
    """Write the dashboard folder ``out`` (index.html + the pages the inputs allow); returns index.html."""
    if report is None and leaderboard is None and history is None:
        raise DashboardError("dashboard: nothing to show: give --report, --leaderboard and/or --history")
    out = Path(out)
    check_writable_dir(out)  # a bad --out fails in one line before any page is built
    out.mkdir(parents=True, exist_ok=True)
    pages = [("index.html", "Dashboard", "regressions and history")]
    if report is not None:
        pages.append(("report.html", "Report", "tables per condition and method, match visualisations"))
    if leaderboard is not None:
        pages.append(("leaderboard.html", "Leaderboard", "matchers on the same detections, with CIs"))
    nav = [(h, n) for h, n, _ in pages]
    if report is not None:
        write_report_page(report, out, nav)
    if leaderboard is not None:
        data, src = _json_file(leaderboard, "leaderboard.json", "leaderboard")
        img = copy_asset(src, "leaderboard.png", out, "leaderboard plot")
        write_leaderboard_page(data, out / "leaderboard.html", image=img, nav=nav)
    ctx = history_context(history, out) if history is not None else None
    return render_page(
        "index.html.j2",
        out / "index.html",
        page="index",
        title="plvo-bench dashboard",
        nav=nav,
        pages=pages,
        history=ctx,
    )
