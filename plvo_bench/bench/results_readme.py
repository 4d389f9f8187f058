"""``results/README.md``, generated from the result JSON files beside it.

Every measured table a newcomer needs is built here from ``results/**/*.json`` (the gate
baselines in ``results/baselines/`` are listed, not tabulated), with each file's provenance
under its tables: commit and dirty flag, the exact command, cores and load, the date; or the
file's honest ``"unknown: ..."``, next to what the file itself happens to record. Nothing is
typed by hand, so the numbers in the README are the numbers in the files.

The output depends only on the files' contents: files in sorted order, no generation date,
fixed number formats. :func:`check_results_readme` is what CI runs: the committed README must
equal what :func:`render_results_readme` makes of the committed JSON.

A file of a known kind whose structure has changed is not skipped: its section says that its
tables could not be built and why (a test keeps that text out of the committed README). A
result file of no known kind gets a one-line listing with its provenance.
"""

from __future__ import annotations

import difflib
import fnmatch
import json
import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..atomic import write_text
from ..eval.markdown import md_cell
from ..provenance import UNKNOWN_PROVENANCE

README = "README.md"
BASELINES = "baselines"  # gate baselines (nightly records): listed with their own commit, not tabulated
NOT_RENDERED = "tables not rendered"  # marks a known file whose structure the generator no longer reads

Lines = list[str]


# ----------------------------------------------------------------------------- formatting


def _f(x: Any, fmt: str = ".2f", scale: float = 1.0) -> str:
    """A number as ``fmt`` ('-' for an absent value; NaN stays visible as 'nan')."""
    if x is None or isinstance(x, bool) or not isinstance(x, (int, float)):
        return "-"
    return format(scale * x, fmt)


def _pct(x: Any, digits: int = 1) -> str:
    """A fraction in [0, 1] as a percentage."""
    return _f(x, f".{digits}f", 100.0)


def _yes(x: Any) -> str:
    return "-" if x is None else ("yes" if x else "no")


_cell = md_cell  # the one Markdown cell rule (eval/markdown.py)


def _code(s: Any) -> str:
    """``s`` as inline code, fenced by more backticks than it contains."""
    s = str(s)
    fence = "`" * (max((len(run) for run in re.findall(r"`+", s)), default=0) + 1)
    pad = " " if s.startswith("`") or s.endswith("`") else ""
    return f"{fence}{pad}{s}{pad}{fence}"


def _table(header: Iterable[str], rows: Iterable[Iterable[Any]]) -> Lines:
    header = list(header)
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(_cell(c) for c in row) + " |" for row in rows]
    return out + [""]


def _ci(ci: dict | None, fmt: str = ".3f", scale: float = 1.0) -> str:
    """``mean [lo, hi]`` of a bootstrap CI dict (keys ``lo``/``hi`` or ``low``/``high``; no
    bounds: a single drive, no interval)."""
    if not ci or ci.get("mean") is None:
        return "-"
    lo, hi = ci.get("lo", ci.get("low")), ci.get("hi", ci.get("high"))
    if lo is None or hi is None:
        return _f(ci["mean"], fmt, scale)
    return f"{_f(ci['mean'], fmt, scale)} [{_f(lo, fmt, scale)}, {_f(hi, fmt, scale)}]"


def _wxh(size: Any) -> str:
    return f"{size[0]}x{size[1]}" if isinstance(size, list) and len(size) == 2 else "-"


# ----------------------------------------------------------------------------- provenance


def provenance_line(data: dict) -> str:
    """One line saying what produced ``data`` (its ``provenance`` key), for under its tables."""
    p = data.get("provenance")
    if isinstance(p, dict):
        return "Provenance: " + "; ".join(_known(p)) + "."
    if isinstance(p, str):
        seen = _self_recorded(data)
        return f"Provenance: {p}." + (f" The file itself records: {', '.join(seen)}." if seen else "")
    return "Provenance: missing (the file has no provenance key)."


def _obj(x: Any) -> dict:
    return x if isinstance(x, dict) else {}


def _flag(x: Any, yes: str, no: str) -> str:
    """``yes`` / ``no`` for a recorded boolean, nothing when it was not recorded."""
    return yes if x is True else no if x is False else ""


def _known(p: dict) -> list[str]:
    if p.get("commit"):
        dirty = _flag(p.get("dirty"), " (dirty: tracked files differed from it)", " (clean)")
        commit = f"commit {_code(p['commit'][:12])}{dirty}"
    else:
        commit = f"commit unknown ({p.get('commit_reason', 'no reason recorded')})"
    m = p.get("machine") or {}
    cores = f"{m.get('cpu_count', '?')} cores"
    if m.get("usable_cpus") not in (None, m.get("cpu_count")):
        cores += f" ({m['usable_cpus']} usable)"
    load = m.get("load_avg")
    if isinstance(load, list) and len(load) == 3:
        cores += ", load " + " / ".join(_f(x) for x in load) + " (1 / 5 / 15 min)"
    return [commit, f"command {_code(p.get('command', '?'))}", cores, str(p.get("date", "no date"))]


def _self_recorded(data: dict) -> list[str]:
    """What a file without provenance records about its own origin, quoted as the file has it."""
    out = []
    code = _obj(data.get("code"))
    commit = code.get("commit") or data.get("git_commit")
    if isinstance(commit, str):
        dirty = _flag(code.get("dirty"), ", dirty", ", clean")
        out.append(f"commit {_code(commit[:12])}{dirty}")
    if isinstance(data.get("command"), str):
        out.append(f"command {_code(data['command'])}")
    machine = _obj(data.get("machine"))
    if isinstance(machine.get("cpu_count"), int):
        out.append(f"{machine['cpu_count']} cores")
    if isinstance(data.get("load_avg_before"), list):
        out.append("load before " + " / ".join(_f(x) for x in data["load_avg_before"]))
    date = data.get("date") or data.get("created")
    if isinstance(date, str):
        out.append(f"date {date}" + ("" if date.endswith(("Z", "+00:00")) else " (no time zone)"))
    return out


# ----------------------------------------------------------------------------- benchmarks


def _render(d: dict) -> Lines:
    head = (
        f"{_wxh(d['resolution'])}, {d['spp']} spp, quality {d['quality']}, {d['frames_per_condition']} frames "
        f"per condition, variant {_code(d['variant']['name'])}; total {_f(d['total_wall_s'], '.1f')} s. "
        f"Pipeline overhead ratio target <= {d['overhead_target']}: {'met' if d['overhead_ok'] else 'NOT met'}. "
        "Steady = mean over the frames after the first (JIT warm-up); stage times in s summed over the frames."
    )
    cols = ["first_frame_s", "steady_frame_s", "stereo_pairs_per_s", "scene_load_s", "raw_render_s"]
    cols += ["raw_gt_render_s", "denoise_s", "pipeline_wall_s"]
    rows = [
        [c, v["frames"], *(_f(v[k], ".4g") for k in cols), _f(v["overhead_ratio"], ".3f")]
        for c, v in d["conditions"].items()
    ]
    header = ["condition", "frames", "first frame s", "steady s per stereo pair", "stereo pairs/s", "scene load s"]
    header += ["raw render s", "GT render s", "denoise s", "pipeline wall s", "overhead ratio"]
    return [head, "", *_table(header, rows)]


def _noise(d: dict) -> Lines:
    legacy = d["legacy_setting"]
    head = (
        f"Frame {d['frame']}, {d['camera']} camera, {_wxh(d['resolution'])}; reference {d['reference_spp']} spp. "
        "Noise in 8-bit levels (render noise: deviation from the converged reference; raw = before the "
        "denoiser); ORB repeatability vs the reference, both ways; LSD = segments >= 20 px, ratio to the "
        f"reference; time per stereo pair with GT, legacy = {legacy['integrator']} {legacy['spp']} spp, "
        f"denoiser {legacy['denoiser']}."
    )
    header = ["condition", "integrator, spp, denoiser", "render noise (raw)", "sensor noise", "PSNR dB (raw)"]
    header += ["ORB repeat. / of ref", "LSD / ref", "s per pair (legacy)", "targets met"]
    rows = []
    for c, v in d["conditions"].items():
        feat = v["features"]
        rows.append(
            [
                c,
                f"{v['integrator']}, {v['spp']}, {v['denoiser']}",
                f"{_f(v['render_sigma'])} ({_f(v['render_sigma_raw'])})",
                _f(v["sensor_sigma"]),
                f"{_f(v['psnr_db'], '.1f')} ({_f(v['psnr_raw_db'], '.1f')})",
                f"{_f(feat['orb_repeatability'])} / {_f(feat['orb_repeatability_of_ref'])}",
                _f(feat["lsd20_ratio"]),
                f"{_f(v['s_per_stereo_pair'], '.1f')} ({_f(v['legacy_s_per_stereo_pair'], '.1f')})",
                "all"
                if all(v["targets_met"].values())
                else "NOT: " + ", ".join(k for k, ok in v["targets_met"].items() if not ok),
            ]
        )
    out = [head, "", *_table(header, rows)]
    for c, v in d["conditions"].items():
        k = v.get("koschmieder")
        if k:
            out += [
                f"Koschmieder fit ({c}, {k['pixels']} pixels): beta {_f(k['beta'], '.4f')} /m vs configured "
                f"{_f(k['beta_configured'], '.4f')} ({_pct(k['beta_error'])} % off), airlight {_f(k['airlight'])}, "
                f"relative residual {_pct(k['relative_residual'])} %.",
                "",
            ]
    if d.get("fog_sweep"):  # absent or null: run with --no-sweep
        out += [f"Fog sweep run with it ({_code(d['fog_sweep']['scenario'])}):", "", *_fog_table(d["fog_sweep"])]
    return out


_FOG_COLS = (  # key, header, format (a column the file does not have is left out)
    ("visibility_m", "visibility m", ".0f"),
    ("orb_per_frame", "ORB keypoints/frame", ".1f"),
    ("clear_orb_repeated", "clear keypoints still found", ".2f"),
    ("orb_repeatability_vs_clear", "of its keypoints, found in clear", ".2f"),
    ("lsd20_per_frame", "LSD >= 20 px/frame", ".1f"),
)


def _fog_table(d: dict) -> Lines:
    conds = d["conditions"]
    cols = [c for c in _FOG_COLS if any(c[0] in v for v in conds.values())]
    rows = [[c, *(_f(v.get(k), f) for k, _, f in cols)] for c, v in conds.items()]
    mono = ", ".join(f"{k} {_yes(ok)}" for k, ok in d["monotone"].items())
    return [*_table(["condition", *(h for _, h, _ in cols)], rows), f"Monotone in fog density: {mono}.", ""]


def _fog_sweep(d: dict) -> Lines:
    return [f"Scenario {_code(d['scenario'])}, per frame:", "", *_fog_table(d)]


def _ci_cell(c: dict, fmt: str) -> str:
    if not c:
        return "-"
    return f"{_f(c['mean'], fmt)} [{_f(c['lo'], fmt)}, {_f(c['hi'], fmt)}]"


def _sweep(d: dict) -> Lines:
    """``bench sweep KNOB``: features and VO per condition along the knob, with CIs."""
    methods = list(next(iter(d["conditions"].values())).get("vo", {}))
    rows = []
    for name in d["order"]:
        c = d["conditions"][name]
        vo = [_ci_cell(c["vo"][m]["ate_rmse_m"], ".3f") for m in methods]
        rows.append([name, _f(c["x"], ".4g"), _f(c["orb_per_frame"]["mean"], ".1f"),
                     _ci_cell(c["ref_orb_repeated"], ".3f"), _ci_cell(c.get("ref_orb_above_chance") or {}, ".3f"),
                     _f(c["lsd20_per_frame"]["mean"], ".1f"), *vo])  # fmt: skip
    header = [
        "condition", d["x_label"], "ORB/frame (FAST 20)", f"{d['reference']} keypoints found", "above chance",
        "LSD >= 20 px/frame", *(f"ATE m {_code(m)}" for m in methods),
    ]  # fmt: skip
    mono = ", ".join(f"{k} {_yes(v['monotone'])} (strict {_yes(v['strict'])})" for k, v in d["monotone"].items())
    floor = d.get("noise_floor")
    note = (
        f" Sensor-noise floor ({_code(floor['condition'])}): {_ci_cell(floor['ref_orb_repeated'], '.3f')}."
        if floor
        else ""
    )
    return [
        f"Knob {_code(d['knob'])}, scenario {_code(d['scenario'])}, {d['drives']} drive(s); CIs: frames (features), "
        f"drives (ATE).{note}",
        "",
        *_table(header, rows),
        f"Falls beyond its CI along the knob: {mono}.",
        "",
    ]


_STAGES = ("detect", "describe", "stereo", "match", "pose", "total")


def _vo_row(label: str, v: dict) -> list[str]:
    ms = v["median_stage_ms"]
    stages = [_f(ms.get(s), ".1f") for s in _STAGES]
    return [label, v["mode"], _f(v["fps"], ".1f"), *stages, _f(v["tracked_pct"], ".1f"), _f(v["ate_rmse_m"], ".4f")]


def _vo(d: dict) -> Lines:
    load = lambda k: " / ".join(_f(x) for x in d.get(k) or []) or "-"  # noqa: E731
    head = (
        f"Sequence {_code(d['sequence'])}, {_wxh(d['resolution'])}, {d['frames']} frames; load average before "
        f"{load('load_avg_before')}, after {load('load_avg_after')}. {d.get('stages_note', '')}"
    ).rstrip()
    rows = [_vo_row(_code(name), v) for name, v in d["methods"].items()]
    if "target_serial" in d:
        rows.append(_vo_row(f"{_code(d['target_serial']['method'])} serial", d["target_serial"]))
    header = ["method", "mode", "FPS", *(f"{s} ms" for s in _STAGES), "tracked %", "ATE m"]
    out = [head, "", *_table(header, rows)]
    t = d.get("target")
    if t:
        ok = "met" if t["ok"] else "NOT met"
        out += [
            f"Target: {_code(t['method'])} >= {t['fps']} FPS at {_wxh(t['resolution'])}: "
            f"{_f(t['measured_fps'], '.1f')} FPS, {ok}.",
            "",
        ]
    return out


def _matcher(d: dict) -> Lines:
    head = f"Pair {_code(d['pair'])}, median of {d['runs']} runs, CPU."
    rows = [
        [
            " / ".join(str(k) for k in r["keypoints"]),
            r["threads"],
            _f(r["xfeat_detect_describe_s"], ".1f", 1e3),
            _f(r["point_gnn_s"], ".1f", 1e3),
            _f(r["lighterglue_s"], ".1f", 1e3),
        ]
        for r in d["points"]
    ]
    header = ["keypoints", "threads", "XFeat detect+describe ms", "P-point GNN ms", "LighterGlue ms"]
    ln = d["lines"]
    lines = (
        f"Lines ({' / '.join(map(str, ln['lines']))} LSD segments, {' / '.join(map(str, ln['lpoints']))} L-points): "
        f"L-point GNN + vote {_f(ln['lpoint_gnn_vote_s'], '.1f', 1e3)} ms, "
        f"SOLD2-style NW {_f(ln['sold2_nw_s'], '.1f', 1e3)} ms."
    )
    return [head, "", *_table(header, rows), lines, ""]


def _engine(d: dict) -> Lines:
    head = (
        f"Suite {_code(d['suite'])}, {d['frames']} frames; outputs byte-identical across engines: "
        f"{_yes(d['identical_bytes'])} ({d['files_compared']} files compared). {d.get('note', '')}"
    ).rstrip()
    rows = [
        [
            name,
            _f(v["wall_s"], ".2f"),
            _f(v["frames_per_s"], ".3f"),
            v.get("threads_per_worker", "-") if v.get("threads_per_worker") is not None else "-",
            _f(v["speedup_vs_local1"], ".2f"),
            _f(v["overhead_vs_serial_pct"], ".1f"),
            _yes(v["identical_to_serial"]),
        ]
        for name, v in d["engines"].items()
    ]
    header = [
        "engine",
        "wall s",
        "frames/s",
        "threads/worker",
        "speedup vs local-1",
        "overhead vs serial %",
        "identical",
    ]
    out = [head, "", *_table(header, rows)]
    if d.get("speedup_2_vs_1_worker_1t") is not None:
        out += [f"Speed-up of 2 workers over 1 (1 thread each): {_f(d['speedup_2_vs_1_worker_1t'])}.", ""]
    return out


def _line_detect(d: dict) -> Lines:
    r = d["rule"]
    head = (
        f"Every {d['stride']}th frame, camera(s) {', '.join(d['cameras'])}, {len(d['sequences'])} sequences. "
        f"A detection is correct within {r['px']:g} px and {r['max_deg']:g} deg of a GT segment, "
        f"{_pct(r['min_overlap'], 0)} % inside it; GT shorter than {r['min_gt_length']:g} px ignored "
        f"({_code(r['doc'])})."
    )
    header = [
        "detector",
        "condition",
        "images",
        "det/img",
        "P %",
        "R %",
        "F1 %",
        "R visible %",
        "length F1 %",
        "ms/img",
    ]
    rows = []
    for name, det in d["detectors"].items():
        for cond, v in [*det["conditions"].items(), ("all", det["overall"])]:
            ms = _f(det.get("ms_per_image_median")) if cond == "all" else ""
            rows.append(
                [
                    name,
                    cond,
                    v["images"],
                    _f(v["detections_per_image"], ".1f"),
                    _pct(v["precision"]),
                    _pct(v["recall"]),
                    _pct(v["f1"]),
                    _pct(v["recall_visible"]),
                    _pct(v["length_f1"]),
                    ms,
                ]
            )
    out = [head, "", *_table(header, rows)]
    for name, c in (d.get("comparison") or {}).items():
        verdict = "beats" if c["beats_reference"] else "does not beat"
        out += [f"{_code(name)} {verdict} {_code(c['reference'])} on segment F1 in every condition and overall.", ""]
    return out


# ----------------------------------------------------------------------------- reports and leaderboards


def _report(d: dict) -> Lines:
    """Table I (ATE RMSE) and Table II (matches inside the VO) of ``plvo-bench report``."""
    rows = [
        [cond, m, *(_f(v.get(k), ".4f") for k in ("points", "lines", "both"))]
        for cond, methods in d["table_rmse"].items()
        for m, v in methods.items()
    ]
    out = [
        "Table I: ATE RMSE (m), no alignment.",
        "",
        *_table(["condition", "method", "points", "lines", "both"], rows),
    ]
    conds = list(d["table_rmse"])
    rows = [
        [m, kind, *(_pr(per.get(c)) for c in conds)]
        for m, kinds in d["table_matches"].items()
        for kind, per in kinds.items()
    ]
    out += ["Table II: matches inside the VO, GT precision / recall % summed over all frame pairs.", ""]
    return out + _table(["method", "features", *conds], rows)


def _pr(cell: dict | None) -> str:
    if not cell or cell.get("precision") is None:
        return "-"
    return f"{_pct(cell['precision'])} / {_pct(cell['recall'])}"


_SUITE_COLS = (  # metric, header, format, scale: the suite report's columns
    ("ate_rmse_m", "ATE RMSE m", ".3f", 1.0),
    ("rpe_trans_pct", "RPE %", ".2f", 1.0),
    ("rpe_rot_deg_per_100m", "RPE deg/100 m", ".2f", 1.0),
    ("tracked_pct", "tracked %", ".1f", 1.0),
    ("point_precision", "point P %", ".1f", 100.0),
    ("point_recall", "point R %", ".1f", 100.0),
    ("line_precision", "line P %", ".1f", 100.0),
    ("line_recall", "line R %", ".1f", 100.0),
)


def _suite_report(d: dict) -> Lines:
    head = (
        f"Suite {_code(d['suite_file'])}: mean [{_pct(d['ci_level'], 0)} % bootstrap CI over drives] per condition "
        f"and method (bootstrap seed {d['bootstrap_seed']}); a single drive has no interval."
    )
    cols = [c for c in _SUITE_COLS if c[0] in d["metrics"]]
    rows = [
        [cond, _code(m), (v.get("ate_rmse_m") or {}).get("n", "-"), *(_ci(v.get(k), f, sc) for k, _, f, sc in cols)]
        for cond, methods in d["table"].items()
        for m, v in methods.items()
    ]
    out = [head, "", *_table(["condition", "method", "drives", *(h for _, h, _, _ in cols)], rows)]
    if d.get("paired") and d.get("compare"):
        a, b = d["compare"]
        out += [f"Paired difference ATE({_code(a)}) - ATE({_code(b)}) on the same drives:", ""]
        rows = [[c, v["n"], _ci(v), _ci(v["relative"], ".1f", 100.0)] for c, v in d["paired"].items()]
        out += _table(["condition", "drives", "mean difference m [CI]", "mean relative change % [CI]"], rows)
    failed = d.get("failed") or []
    return out + ([f"Failed units: {len(failed)}.", ""] if failed else [])


def _is_leaderboard(d: dict) -> bool:
    return {"protocol", "points", "lines", "conditions", "sequences"} <= d.keys()


def _leaderboard(d: dict) -> Lines:
    by_cond = _pool_columns(d["conditions"])
    n_seq = max(len(v) for v in by_cond.values())
    head = (
        f"{d['pairs']} pairs of left frames (i, i+{d['gap']}) from {len(d['sequences'])} sequences"
        + (f", at most {d['max_pairs']} per sequence" if d.get("max_pairs") else "")
        + f"; moving objects masked ({d['mask']}). Every matcher of a table sees the same detections. "
        "Precision / recall % against exact GT"
        + (", pooled per condition over the sequences (summed counts)." if n_seq > 1 else ".")
    )
    out = [head, ""]
    for kind, title in (("points", "Point matchers"), ("lines", "Line matchers")):
        res = d[kind]["results"]
        if res:
            rows = [[label, *(_pooled(per, cols) for cols in by_cond.values())] for label, per in res.items()]
            out += [f"{title}:", "", *_table([kind[:-1] + " matcher", *by_cond], rows)]
    skipped = d.get("skipped") or []
    if skipped:
        out += ["Skipped (not installed): " + ", ".join(f"{s['method']} ({s['kind']})" for s in skipped) + ".", ""]
    return out


def _pool_columns(columns: list[str]) -> dict[str, list[str]]:
    """Leaderboard columns (``sequence/condition`` or a bare condition) grouped by condition,
    in first-seen order."""
    out: dict[str, list[str]] = {}
    for c in columns:
        out.setdefault(c.rsplit("/", 1)[-1], []).append(c)
    return out


def _pooled(per: dict, cols: list[str]) -> str:
    """Precision / recall of one matcher over ``cols``, from the summed counts (one column: its own)."""
    cells = [per[c] for c in cols if c in per]
    if len(cells) == 1:
        return _pr(cells[0])
    counts = [c["counts"] for c in cells]
    ev, gt = sum(c["evaluable"] for c in counts), sum(c["gt_pairs"] for c in counts)
    if not ev or not gt:
        return "-"
    return f"{_pct(sum(c['correct'] for c in counts) / ev)} / {_pct(sum(c['recalled'] for c in counts) / gt)}"


# ----------------------------------------------------------------------------- training


_TRAIN_COLS = (
    ("precision", "P %", _pct),
    ("recall", "R %", _pct),
    ("f1", "F1 %", _pct),
    ("length_f1", "length F1 %", _pct),
    ("recall_visible", "R visible %", _pct),
    ("detections_per_image", "det/img", lambda x: _f(x, ".1f")),
    ("loss", "val loss", lambda x: _f(x, ".4f")),
)


def _train(d: dict) -> Lines:
    what = d.get("net") or d.get("kind")
    sel, step = d["selected"] or {}, d["step"]
    head = (
        f"{_code(what)}: {step} steps (seed {_seed(d)}), {d.get('threads', '-')} thread(s), "
        f"{_f(d.get('elapsed_s'), '.0f')} s in training steps; "
        f"checkpoint selected by {sel.get('select', '-')} on the validation worlds."
    )
    rows = [
        (f"selected weights, all validation data (step {sel.get('step', step)})", d.get("val")),
        (f"last step, all validation data (step {step})", d.get("val_last") if sel.get("step") != step else None),
        (f"at selection, validation subset (step {sel.get('step', '-')})", sel or None),
        *((f"baseline: {name}", v) for name, v in (d.get("val_baselines") or {}).items()),
    ]
    rows = [(label, v) for label, v in rows if v]
    cols = [c for c in _TRAIN_COLS if any(c[0] in v for _, v in rows)]
    table = [[label, *(fmt(v.get(k)) for k, _, fmt in cols)] for label, v in rows]
    return [head, "", *_table(["weights", *(h for _, h, _ in cols)], table)]


def _seed(d: dict) -> Any:
    cfg = d.get("config") or {}
    return cfg.get("seed", (cfg.get("train") or {}).get("seed", "-"))


def _is_train_record(d: dict) -> bool:
    return "selected" in d and "step" in d and ("net" in d or "kind" in d)


# ----------------------------------------------------------------------------- gate, CI width, checks


def _gate_check(d: dict) -> Lines:
    methods = d["methods"] if isinstance(d["methods"], str) else ", ".join(_code(m) for m in d["methods"])
    head = (
        f"Suite {_code(d['suite'])}, methods {methods}, gate {_code(d['gate'])}: {d['reruns']} unchanged reruns "
        f"after an accepted baseline, then a seeded regression ({_code(d['regression'])}). False alarms: "
        f"{d['false_alarms']} under the gate as it is now ({d['false_alarms_when_run']} when the reruns ran); "
        f"regression flagged: {_yes(d['regression_flagged'])} ({len(d['regression_flags'])} flags); target met: "
        f"{_yes(d['target_met'])}."
    )
    out = [head, "", "Marks when each step ran:", "", *_marks_table(d["steps"], wall=True)]
    if d.get("regated"):
        out += ["The same records judged by the gate as it is now:", "", *_marks_table(d["regated"], wall=False)]
    return out


def _marks_table(steps: dict, wall: bool) -> Lines:
    kinds = ("ok", "regressed", "improved", "not comparable")
    rows = []
    for name, s in steps.items():
        if "exit_code" not in s:
            continue  # the accept step: no marks
        marks = s.get("marks") or {}
        row = [name, s["exit_code"], *([_f(s.get("wall_s"), ".0f")] if wall else [])]
        rows.append(row + [marks.get(k, 0) for k in kinds] + [len(s.get("changes") or [])])
    header = ["step", "exit code", *(["wall s"] if wall else []), *kinds, "flags"]
    return _table(header, rows)


def _ci_width(d: dict) -> Lines:
    head = (
        f"Suite {_code(d['suite'])}, condition {d['condition']}, method {_code(d['method'])}; the change "
        f"{_code(d['set'])} on the same drives. ATE mean with its 95 % bootstrap CI; paired: mean relative "
        "change of ATE per drive; a 20 % change is seen when the paired CI half-width is below 20 %."
    )
    rows = [
        [
            mode,
            len(v["drives"]),
            _ci(v["ate_mean"]),
            _f(v["ate_ci_halfwidth_pct"], ".1f"),
            _ci(v["paired_relative_change"], "+.1f", 100.0),
            _f(v["paired_halfwidth_pct"], ".1f"),
            _yes(v["sees_20pct"]),
        ]
        for mode, v in d.items()
        if isinstance(v, dict) and "drives" in v
    ]
    header = ["mode", "drives", "ATE m [CI]", "CI half-width %", "paired change % [CI]", "paired half-width %"]
    return [head, "", *_table([*header, "sees 20 %"], rows)]


def _fuzz(d: dict) -> Lines:
    stages = [k for k, v in d.items() if isinstance(v, dict) and "counts" in v and v.get("n")]
    rows = [
        [k, d[k]["n"], ", ".join(f"{o} {n}" for o, n in d[k]["counts"].items()), _f(d[k]["wall_s"], ".1f")]
        for k in stages
    ]
    bad = {k: n for k, n in d["totals"].items() if n}
    verdict = "none" if not bad else ", ".join(f"{k} {n}" for k, n in bad.items())
    return [
        f"Seed {d['seed']}. Failures (traceback, hang, silent success, write outside --out, ...): {verdict}.",
        "",
        *_table(["stage", "cases", "outcomes", "wall s"], rows),
    ]


def _kill_resume(d: dict) -> Lines:
    target = d.get("input") or d.get("scenario")
    return [
        f"{_code(target)}: {len(d['trials'])} trials, {d['kills']} kills ({d['kills_mid_render']} mid-render); "
        f"failed trials {d['failed_trials']} (a resumed output that differs from the uninterrupted "
        f"reference's {d['reference_files']} files, or a leftover temporary, fails a trial).",
        "",
    ]


def _sold2_check(d: dict) -> Lines:
    runs = d["runs"]
    failures = sum(len(r["failures"]) for r in runs.values())
    caught = sum(bool(c["caught"]) for c in d["controls"].values())
    return [
        f"SOLD2 (commit {_code(d['sold2']['commit'][:12])}, unmodified: {_yes(d['sold2']['unmodified'])}) loaded the "
        f"export in {len(runs)} dataset modes with {failures} failures; {caught} / {len(d['controls'])} broken "
        f"controls caught; ok: {_yes(d['ok'])}.",
        "",
    ]


def _reproduction(d: dict) -> Lines:
    rows = [["renders", "identical" if d["renders_identical"] else "DIFFERENT", "-"]]
    rows += [[k, f"{d[k]['n_changed']} values changed", d[k]["n_newly_recorded"]] for k in ("report", "leaderboard")]
    return [d.get("note", ""), "", *_table(["compared", "outcome", "newly recorded keys"], rows)]


# ----------------------------------------------------------------------------- kinds


@dataclass(frozen=True)
class Kind:
    title: str
    about: str
    patterns: tuple[str, ...]  # fnmatch patterns on the path relative to results/
    render: Callable[[dict], Lines]
    accepts: Callable[[dict], bool] = lambda d: True

    def matches(self, rel: str, data: dict) -> bool:
        return any(fnmatch.fnmatchcase(rel, p) for p in self.patterns) and self.accepts(data)


KINDS: tuple[Kind, ...] = (
    Kind(
        "Rendering speed",
        "`plvo-bench bench render`: seconds per stereo pair per condition.",
        ("bench_render*.json",),
        _render,
    ),
    Kind(
        "Noise",
        "`plvo-bench bench noise`: are the conditions hard for the right reasons?",
        ("bench_noise*.json",),
        _noise,
    ),
    Kind(
        "Fog sweep",
        "`plvo-bench bench fog-sweep`: detections vs fog visibility.",
        ("bench_fog_sweep*.json",),
        _fog_sweep,
    ),
    Kind(
        "Sweeps",
        "`plvo-bench bench sweep KNOB`: one physical knob; robustness curve in `robustness_<knob>.png`.",
        ("bench_sweep_*.json",),
        _sweep,
    ),
    Kind("VO speed", "`plvo-bench bench vo`: FPS and median ms per stage.", ("bench_vo*.json",), _vo),
    Kind(
        "Matcher speed",
        "`plvo-bench bench matcher`: learned matchers' time per pair.",
        ("bench_matcher*.json",),
        _matcher,
    ),
    Kind(
        "Suite engines",
        "`plvo-bench bench engine`: one suite rendered by each engine.",
        ("bench_engine*.json",),
        _engine,
    ),
    Kind(
        "Line detection",
        "`plvo-bench bench line-detect`: detectors against the exact 2D GT.",
        ("bench_line_detect*.json",),
        _line_detect,
    ),
    Kind(
        "Default scenario report",
        "`plvo-bench all scenarios/default.toml`: Table I and II of its report (all tables: `report.md` beside it).",
        ("*report.json",),
        _report,
        lambda d: "table_rmse" in d,
    ),
    Kind(
        "Suite reports",
        "`plvo-bench suite report` / `nightly`: mean and CI over drives (per drive: `report.md` beside it).",
        ("*report.json",),
        _suite_report,
        lambda d: "table" in d and "suite_file" in d,
    ),
    Kind(
        "Matcher leaderboards",
        "`plvo-bench leaderboard`: every matcher on the same detections (per sequence: the `.md` beside it).",
        ("*.json",),
        _leaderboard,
        _is_leaderboard,
    ),
    Kind(
        "Trained networks",
        "`plvo-bench train-matcher` / `train-detector` records.",
        ("*.record.json",),
        _train,
        _is_train_record,
    ),
    Kind(
        "Nightly gate check",
        "`tests/gate_check.py`: false alarms and a seeded regression.",
        ("gate_check_*.json",),
        _gate_check,
    ),
    Kind(
        "CI width", "`tests/ci_width_check.py`: which change the nightly's CI can see.", ("ci_width*.json",), _ci_width
    ),
    Kind("Fuzzing", "`tests/fuzz_cli.py`: hostile inputs through the loaders and the CLI.", ("fuzz*.json",), _fuzz),
    Kind(
        "Kill and resume",
        "`tests/kill_resume.py`: renders killed mid-way and resumed.",
        ("kill_resume*.json",),
        _kill_resume,
    ),
    Kind(
        "SOLD2 export check",
        "`tests/sold2_check.py`: the SOLD2 export read by SOLD2's own loaders.",
        ("sold2_check*.json",),
        _sold2_check,
    ),
    Kind(
        "Reproduction",
        "`tests/compare_reports.py`: a rerun of the main job against the shipped results.",
        ("*_reproduction.json",),
        _reproduction,
    ),
)


def kind_of(rel: str, data: Any) -> Kind | None:
    """The first kind whose pattern and structure fit (None: an unknown result file)."""
    if not isinstance(data, dict):
        return None
    return next((k for k in KINDS if k.matches(rel, data)), None)


# ----------------------------------------------------------------------------- the README


def result_files(results_dir: Path) -> list[Path]:
    """The result JSON files under ``results_dir`` in sorted order, gate baselines left out."""
    return sorted(p for p in results_dir.rglob("*.json") if p.relative_to(results_dir).parts[0] != BASELINES)


def _load(p: Path) -> tuple[Any, str | None]:
    try:
        return json.loads(p.read_text(encoding="utf-8")), None
    except (OSError, UnicodeDecodeError, ValueError) as e:
        return None, f"not readable JSON ({type(e).__name__}: {e})"


def _file_section(rel: str, data: dict, kind: Kind) -> Lines:
    out = [f"### [`{rel}`]({rel})", ""]
    try:
        out += kind.render(data)
    except (KeyError, TypeError, ValueError, AttributeError, IndexError, ZeroDivisionError) as e:
        out += [f"({NOT_RENDERED}: the file does not have the structure this kind had: {type(e).__name__}: {e})", ""]
    return out + [provenance_line(data), ""]


def _baselines(results_dir: Path) -> Lines:
    files = sorted((results_dir / BASELINES).glob("*.json"))
    if not files:
        return []
    out = [
        "## Gate baselines",
        "",
        "Accepted nightly records the gate compares against (their own fields say where they came from):",
        "",
    ]
    for p in files:
        d, err = _load(p)
        rel = p.relative_to(results_dir).as_posix()
        if err or not isinstance(d, dict):
            out.append(f"- [`{rel}`]({rel}): {err or 'not a JSON object'}")
            continue
        acc = d.get("accepted") or {}
        out.append(
            f"- [`{rel}`]({rel}): suite {_code(d.get('suite'))}, run {d.get('run_id')}, commit "
            f"{_code(str(d.get('git_commit'))[:12])}, {(d.get('machine') or {}).get('cpu_count', '?')} cores, "
            f"created {d.get('created')}; accepted {acc.get('at', '-')}."
        )
    return out + [""]


def render_results_readme(results_dir: Path) -> str:
    """The text of ``results/README.md`` for the JSON files under ``results_dir``."""
    results_dir = Path(results_dir)
    grouped: dict[str, list[tuple[str, dict]]] = {k.title: [] for k in KINDS}
    others: list[str] = []
    for p in result_files(results_dir):
        rel = p.relative_to(results_dir).as_posix()
        data, err = _load(p)
        kind = None if err else kind_of(rel, data)
        if kind is None:
            why = err or (provenance_line(data) if isinstance(data, dict) else f"a JSON {type(data).__name__}")
            others.append(f"- [`{rel}`]({rel}): {why}")
        else:
            grouped[kind.title].append((rel, data))
    out = [
        "# Results",
        "",
        "Generated by `plvo-bench results-readme` from the JSON files in this folder: do not edit by hand "
        "(CI checks that it matches them). Each file's provenance is under its tables; a file that "
        f'says "{UNKNOWN_PROVENANCE}" was made before result files recorded their commit, command and '
        "machine, and keeps saying so until the command that made it runs again.",
        "",
    ]
    for kind in KINDS:
        if grouped[kind.title]:
            out += [f"## {kind.title}", "", kind.about, ""]
            for rel, data in grouped[kind.title]:
                out += _file_section(rel, data, kind)
    out += _baselines(results_dir)
    if others:
        out += ["## Other result files", "", "Files of no kind this README tabulates:", "", *others, ""]
    return "\n".join(out).rstrip("\n") + "\n"


def write_results_readme(results_dir: Path, out: Path | None = None) -> str:
    """Write the generated README to ``out`` (default ``results_dir/README.md``) atomically; return its text."""
    text = render_results_readme(results_dir)
    write_text(Path(out) if out is not None else Path(results_dir) / README, text)
    return text


def check_results_readme(results_dir: Path) -> list[str]:
    """The differences between the committed ``results_dir/README.md`` and what the generator
    writes now, as unified-diff lines (empty: they match)."""
    path = Path(results_dir) / README
    want = render_results_readme(results_dir)
    if not path.is_file():
        return [f"{path}: missing; write it with: plvo-bench results-readme --results {results_dir}"]
    have = path.read_text(encoding="utf-8")
    if have == want:
        return []
    diff = difflib.unified_diff(
        have.splitlines(), want.splitlines(), f"{path} (committed)", f"{path} (generated)", lineterm=""
    )
    return list(diff)


def results_readme_command(results: str | Path = "results", check: bool = False) -> tuple[int, str]:
    """The body of ``plvo-bench results-readme [--results DIR] [--check]``: (exit code, message).
    ``check``: write nothing; exit 1 with the differences when the committed README is stale."""
    results = Path(results)
    if not results.is_dir():
        return 2, f"{results}: not a folder"
    if check:
        diff = check_results_readme(results)
        if diff:
            return 1, "\n".join(
                [*diff, f"{results / README} is stale: run plvo-bench results-readme --results {results}"]
            )
        return 0, f"{results / README} matches the result files"
    text = write_results_readme(results)
    return 0, f"written {results / README} ({len(text.splitlines())} lines)"
