"""``plvo-bench report``: report.md, report.json and PNG plots from run dirs.

The tables and the report's text are :mod:`plvo_bench.eval.report`; this module draws the
figures (:mod:`plvo_bench.harness.plots`: trajectories, APE, counts, one match image per
method and condition) and writes the files (atomic).
"""

from __future__ import annotations

from pathlib import Path

from ..atomic import write_text
from ..dataset.reader import open_sequence
from ..errors import PlvoError
from ..eval.frames import frame_match_labels, ref_index
from ..eval.report import Report, ReportError, conditions, index_runs, labels, load_run, peer_notes, report_tables
from ..provenance import write_result
from ..runs.runner import sequence_dir_of
from ..vo.methods import MODES, MethodsConfig
from ..vo.records import load_records


def _match_figure(r: dict, out: Path, frame: int | None) -> Path:
    # plots imports matplotlib (0.5 s): loaded when a report is drawn, not by --help
    from ..viz import plots

    records = load_records(r["dir"])
    pairs = [rec for rec in records if rec.index > 0]
    if not pairs:
        raise ReportError(f"{r['dir']}: no frame pairs to draw")
    rec = pairs[len(pairs) // 2] if frame is None else next((p for p in pairs if p.index == frame), None)
    if rec is None:
        raise ReportError(f"{r['dir']}: no record for frame {frame}")
    seq = open_sequence(sequence_dir_of(r["dir"], r["metrics"]))
    prev, cur = seq.frame(ref_index(rec)), seq.frame(rec.index)
    pl, ll = frame_match_labels(rec, prev, cur, seq.intrinsics)
    name = f"matches_{_slug(r['condition'])}_{_slug(r['label'])}_{rec.index:06d}.jpg"  # a photograph: JPEG
    return plots.match_image(
        prev.left, cur.left, rec, pl, ll, out / name, f"{r['label']} {r['condition']} {ref_index(rec)}->{rec.index}"
    )


def _slug(s: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "-" for ch in s).strip("-")


def make_plots(runs: list[dict], out: Path, match_frame: int | None = None) -> tuple[list[Path], list[str]]:
    from ..viz import plots  # matplotlib: see _match_figure

    files, notes = [], []
    for c in conditions(runs):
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
    for lab in labels(runs):
        for mode in MODES:
            rm = [r for r in runs if r["label"] == lab and r["mode"] == mode]
            if rm:
                files.append(
                    plots.counts_per_frame(
                        rm, out / f"counts_{_slug(lab)}_{mode}.png", f"Per-frame counts, {lab} ({mode})"
                    )
                )
    idx = index_runs(runs)
    for c in conditions(runs):
        for lab in labels(runs):
            r = idx.get((lab, "both", c)) or idx.get((lab, "points", c)) or idx.get((lab, "lines", c))
            if r is None:
                continue
            try:
                files.append(_match_figure(r, out, match_frame))
            except PlvoError as e:  # the sequence may have moved: say so in the report
                notes.append(f"match image for {lab} / {c} not drawn: {e}")
    return files, notes


# ----------------------------------------------------------------------------- report


def make_report(
    run_dirs: list[Path],
    out: Path,
    match_frame: int | None = None,
    with_plots: bool = True,
    methods: MethodsConfig | None = None,
) -> Path:
    """Write ``out/report.md``, ``out/report.json`` and the PNG plots; returns report.md.
    ``methods``: the job's ``--config`` / ``--set`` (the peers' notes of its own methods)."""
    if not run_dirs:
        raise ReportError("report: no run directories given")
    runs = [load_run(d) for d in run_dirs]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tables = report_tables(runs)  # before the plots: a bad set of runs fails without drawing
    files, notes = make_plots(runs, out, match_frame) if with_plots else ([], [])
    report = Report(runs, tables, figures=[p.name for p in files], notes=peer_notes(runs, methods) + notes)
    write_result(out / "report.json", report.to_json(root=out), finite=True)
    md = out / "report.md"
    write_text(md, report.markdown())
    return md
