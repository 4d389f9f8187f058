"""Suite report: per condition x method the mean and 95 % bootstrap CI over drives, the
per-drive rows, and an optional paired comparison of two methods on the same drives."""

from __future__ import annotations

import math
from pathlib import Path

from ..atomic import write_text
from ..eval.markdown import md_cell
from ..eval.record import SUITE_HEADLINE
from ..eval.stats import bootstrap_ci, paired_bootstrap
from ..paths import project_path
from ..provenance import write_result
from ..suites.spec import Suite

# every per-drive number of a suite row but the path length (eval.record.SUITE_HEADLINE)
METRICS = tuple(m for m in SUITE_HEADLINE if m != "path_length_m")
# markdown columns of the per-condition table: (metric, header, scale)
COLUMNS = (
    ("ate_rmse_m", "ATE RMSE (m)", 1.0),
    ("rpe_trans_pct", "RPE %", 1.0),
    ("rpe_rot_deg_per_100m", "RPE deg/100 m", 1.0),
    ("seg_trans_pct", "segments %", 1.0),
    ("drift_window_trans_pct", "GT-restarted 10-frame %", 1.0),
    ("tracked_pct", "tracked %", 1.0),
    ("point_precision", "point P %", 100.0),
    ("point_recall", "point R %", 100.0),
    ("line_precision", "line P %", 100.0),
    ("line_recall", "line R %", 100.0),
)
SEED = 0  # one bootstrap stream for the whole report: rerunning it gives the same CIs


def _value(row: dict, metric: str) -> float:
    v = row.get(metric) if row.get("ok") else None
    return float(v) if v is not None else math.nan


def _ci(ci) -> dict:
    """CI as JSON: NaN (no drive, or one drive: no spread) becomes null."""
    return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in ci.to_dict().items()}


def _table(rows: list[dict]) -> dict[str, dict[str, dict[str, dict]]]:
    """{condition: {method: {metric: CI dict}}} over the drives of that condition."""
    out: dict[str, dict[str, dict[str, dict]]] = {}
    for cond in sorted({r["condition"] for r in rows}):
        for method in sorted({r["method"] for r in rows}):
            sel = [r for r in rows if r["condition"] == cond and r["method"] == method]
            if sel:
                out.setdefault(cond, {})[method] = {
                    m: _ci(bootstrap_ci([_value(r, m) for r in sel], seed=SEED)) for m in METRICS
                }
    return out


def _paired(rows: list[dict], a: str, b: str) -> dict[str, dict]:
    """Per condition: CI of mean(ATE_a - ATE_b) over the drives both ran, of the mean
    relative change mean(ATE_a / ATE_b - 1) (a 20 % regression of every drive is 0.2), and
    of the tracked share's difference in points (a lower ATE bought by losing track is no win:
    eval/ranking.py)."""
    out = {}
    for cond in sorted({r["condition"] for r in rows}):
        by = {(r["sequence"], r["method"]): r for r in rows if r["condition"] == cond}
        drives = sorted({s for s, m in by if m == a} & {s for s, m in by if m == b})
        va = [_value(by[(s, a)], "ate_rmse_m") for s in drives]
        vb = [_value(by[(s, b)], "ate_rmse_m") for s in drives]
        ta = [_value(by[(s, a)], "tracked_pct") for s in drives]
        tb = [_value(by[(s, b)], "tracked_pct") for s in drives]
        rel = [x / y - 1.0 if y > 0 else math.nan for x, y in zip(va, vb)]
        out[cond] = {
            **_ci(paired_bootstrap(va, vb, seed=SEED)),
            "relative": _ci(bootstrap_ci(rel, seed=SEED)),
            "tracked_pp": _ci(paired_bootstrap(ta, tb, seed=SEED)),
            "lost_more_drives": sum(x < y for x, y in zip(ta, tb)),  # drives where a tracked less than b
        }
    return out


def _fmt(ci: dict, scale: float = 1.0) -> str:
    if ci["n"] == 0 or ci["mean"] is None:
        return "-"
    if ci["lo"] is None:
        return f"{scale * ci['mean']:.3f} (n=1)"
    return f"{scale * ci['mean']:.3f} [{scale * ci['lo']:.3f}, {scale * ci['hi']:.3f}] (n={ci['n']})"


def _half_width_pct(ci: dict) -> str:
    """Half the CI's width as % of its mean: the smallest unpaired change it can see."""
    if ci["lo"] is None or not ci["mean"]:
        return "-"
    return f"{50.0 * (ci['hi'] - ci['lo']) / abs(ci['mean']):.0f}"


def _markdown(suite: Suite, table: dict, rows: list[dict], paired: dict | None, compare) -> str:
    lines = [
        f"# Suite {suite.name}",
        "",
        suite.meta.description,
        "",
        "Mean [95 % bootstrap CI over drives] (drives) per condition and method: ATE RMSE in metres "
        "(no alignment), RPE over the longest evaluated distance, tracked frames, and precision / recall "
        "of the VO's own temporal point and line matches against the GT ('-': the method exposes none). "
        "ATE CI +-%: half the CI width as % of the mean.",
        "",
        "| condition | method | " + " | ".join(h for _, h, _ in COLUMNS) + " | ATE CI +-% |",
        "|---|---|" + "---|" * (len(COLUMNS) + 1),
    ]
    for cond, methods in table.items():
        for method, m in methods.items():
            cells = [_fmt(m[k], sc) for k, _, sc in COLUMNS]
            lines.append(
                f"| {md_cell(cond)} | `{method}` | " + " | ".join(cells) + f" | {_half_width_pct(m['ate_rmse_m'])} |"
            )
    if paired is not None:
        lines += [
            "",
            f"Paired difference ATE(`{compare[0]}`) - ATE(`{compare[1]}`), same drives:",
            "",
            "| condition | mean difference (m) [95 % CI] | mean relative change [95 % CI] "
            f"| tracked % difference [95 % CI] | drives where `{compare[0]}` tracked less |",
            "|---|---|---|---|---|",
        ]
        lines += [
            f"| {c} | {_fmt(ci)} | {_fmt(ci['relative'])} | {_fmt(ci['tracked_pp'])} | {ci['lost_more_drives']} |"
            for c, ci in paired.items()
        ]
    lines += [
        "",
        "Per drive:",
        "",
        "| sequence | condition | method | ATE RMSE | RPE % | tracked % | status |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in sorted(rows, key=lambda r: (r["condition"], r["method"], r["sequence"])):
        status = "ok" if r.get("ok") else md_cell(f"FAILED: {r['error'][:120]}")
        ate = f"{r['ate_rmse_m']:.3f}" if r.get("ok") else "-"
        if r.get("repeats") and r.get("spread", {}).get("ate_rmse_m"):
            lo, hi = r["spread"]["ate_rmse_m"]  # a stochastic peer: median of its reruns and their range
            ate += f" (median of {r['repeats_ok']}/{r['repeats']}, {lo:.3f}-{hi:.3f})"
        trk = f"{r['tracked_pct']:.1f}" if r.get("ok") else "-"
        rpe = f"{r['rpe_trans_pct']:.2f}" if r.get("ok") and r.get("rpe_trans_pct") is not None else "-"
        where = f"{md_cell(r['sequence'])} | {md_cell(r['condition'])}"
        lines.append(f"| {where} | `{r['method']}` | {ate} | {rpe} | {trk} | {status} |")
    return "\n".join(lines) + "\n"


def write_report(
    suite: Suite, rows: list[dict], out_dir: str | Path, *, compare: tuple[str, str] | None = None
) -> dict:
    out_dir = Path(out_dir)
    table = _table(rows)
    paired = _paired(rows, *compare) if compare else None
    failed = [r for r in rows if not r.get("ok")]
    report = {
        "suite": suite.name,
        "suite_file": project_path(suite.path),
        "metrics": list(METRICS),
        "ci_level": 0.95,
        "bootstrap_seed": SEED,
        "table": table,
        "paired": paired,
        "compare": list(compare) if compare else None,
        "rows": [{k: v for k, v in r.items() if k != "traceback"} for r in rows],
        "failed": failed,
    }
    write_result(out_dir / "report.json", report)
    md = out_dir / "report.md"
    write_text(md, _markdown(suite, table, rows, paired, compare))
    return {**report, "markdown_path": str(md)}
