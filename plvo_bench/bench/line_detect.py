"""``plvo-bench bench line-detect``: line detectors against the exact 2D GT, per condition.

Every named detector of the ``LINE_DETECTORS`` registry (default ``lsd``; also ``fld``,
``edlines`` and the learned ``sold2-lite``) runs on every ``--stride``-th frame of the
given sequences (folders, dataset roots, or a suite's sequences in the cache) and is
scored by :mod:`plvo_bench.eval.line_detection` (segment-level and length-weighted
precision / recall; the rule is that module's docstring). Writes the JSON (default
``results/bench_line_detect.json``), a markdown table beside it (``.md``) and a figure
(``.png``: per condition one frame, per detector one tile, GT green, detections red).

A detector trained on rendered worlds (``sold2-lite``) records the seeds of the worlds
that trained and validated it; scoring it on one of those worlds is refused (the number
would not say how it does on worlds it has not seen) unless ``--allow-seen-worlds``.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..atomic import atomic_path, write_text
from ..bench.vo import BenchError
from ..dataset.cache import entry_label
from ..dataset.identity import sequence_identity
from ..dataset.reader import Sequence, find_sequences
from ..errors import _short
from ..eval.line_detection import (
    DetectionRule,
    EvalSequence,
    Preview,
    compare_to_reference,
    evaluate_detectors,
)
from ..features import LINE_DETECTORS
from ..provenance import RESULTS, machine_info, write_result
from ..runs.runner import sequence_name
from ..settings import LINE_DETECT_SCHEMA, deep_merge, parse_set

DEFAULT_JSON = RESULTS / "bench_line_detect.json"
REFERENCE = "lsd"  # the detector every VO method uses today
TILE_W = 400  # px, width of one figure tile


def parse_sets(sets: list[str], detectors: list[str]) -> dict[str, dict[str, Any]]:
    """``--set`` lines in the one grammar of :mod:`plvo_bench.settings`, here with the key
    ``line_detector.NAME.KEY`` (shorthand ``NAME:KEY``; VALUE a TOML value, strings quoted)
    -> {detector: its settings}, layered key by key; NAME must be one of ``detectors``."""
    out: dict[str, dict[str, Any]] = {d: {} for d in detectors}
    for item in sets:
        line = parse_set(item, LINE_DETECT_SCHEMA)
        name = line.path[1]
        if name not in out:
            raise BenchError(f"--set {_short(item)}: detector {name!r} is not in --detectors ({', '.join(detectors)})")
        out[name] = deep_merge(out[name], line.data["line_detector"][name])
    return out


def _world_seed(seq: Sequence) -> int | None:
    try:
        return int(seq.manifest["seeds"]["scenario"])
    except (KeyError, TypeError, ValueError):
        return None


def open_sequences(paths: list[Path | str], conditions: list[str] | None) -> list[EvalSequence]:
    """Sequences below ``paths`` (condition = folder name), only ``conditions`` if given."""
    seqs = [EvalSequence(Sequence.open(p), p.name) for p in find_sequences(paths)]
    if conditions:
        seqs = [s for s in seqs if s.condition in conditions]
        if not seqs:
            raise BenchError(f"--conditions {' '.join(conditions)}: none of the sequences is of these conditions")
    return seqs


def check_held_out(name: str, det: Any, seqs: list[EvalSequence]) -> bool | None:
    """Whether every sequence is of a world the detector did not see in training (None:
    the detector records no training worlds)."""
    seen = getattr(det, "seen_seeds", None)
    if not seen:
        return None
    shared = sorted({str(s.sequence.path) for s in seqs if _world_seed(s.sequence) in seen})
    if shared:
        raise BenchError(
            f"{name}: {len(shared)} sequence(s) are of worlds its weights were trained or validated on "
            f"(first: {shared[0]}); score it on held-out worlds, or pass --allow-seen-worlds"
        )
    return True


def bench_line_detect(
    paths: list[Path | str],
    detectors: list[str] | None = None,
    *,
    sets: list[str] | None = None,
    stride: int = 4,
    cameras: tuple[str, ...] = ("left",),
    conditions: list[str] | None = None,
    out_json: str | Path | None = None,
    allow_seen_worlds: bool = False,
    previews: int = 1,
    progress: bool = True,
) -> dict[str, Any]:
    names = list(dict.fromkeys(detectors or [REFERENCE]))
    confs = parse_sets(sets or [], names)
    dets = {n: LINE_DETECTORS.create(n, **confs[n]) for n in names}  # settings checked before the sequences open
    seqs = open_sequences(paths, conditions)
    held_out = {n: None if allow_seen_worlds else check_held_out(n, dets[n], seqs) for n in names}
    rule = DetectionRule()
    t0 = time.perf_counter()
    scores, shown = evaluate_detectors(
        seqs, dets, stride=stride, cameras=cameras, rule=rule, progress=progress, previews=previews
    )
    result = {
        "benchmark": "line_detect",
        "rule": {**rule.as_dict(), "doc": "plvo_bench/eval/line_detection.py"},
        "stride": stride,
        "cameras": list(cameras),
        "sequences": [
            {  # what each sequence is, not where it lay
                "name": entry_label(s.sequence.path) or sequence_name(s.sequence.path, s.sequence),
                "identity": sequence_identity(s.sequence.path),
                "condition": s.condition,
                "world_seed": _world_seed(s.sequence),
            }
            for s in seqs
        ],
        "detectors": {
            n: {"conf": getattr(dets[n], "conf", confs[n]), "held_out": held_out[n], **scores[n].as_dict()}
            for n in names
        },
        "comparison": compare_to_reference(scores, REFERENCE),
        "wall_s": round(time.perf_counter() - t0, 1),
        "machine": machine_info(),
        "date": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    out = Path(out_json) if out_json else DEFAULT_JSON
    write_result(out, result, finite=True)
    write_text(out.with_suffix(".md"), to_markdown(result))
    if shown:
        write_figure(out.with_suffix(".png"), shown, names)
    return result


# ----------------------------------------------------------------------------- outputs


def _f(v: Any) -> str:
    return "-" if v is None else f"{100 * v:.1f}"


def table_rows(result: dict[str, Any]) -> list[str]:
    head = "| detector | condition | images | det/img | P % | R % | F1 % | R vis % | len P % | len R % | ms/img |"
    rows = [head, "|" + "---|" * 11]
    for name, d in result["detectors"].items():
        for cond, c in [*d["conditions"].items(), ("all", d["overall"])]:
            rows.append(
                f"| {name} | {cond} | {c['images']} | {c['detections_per_image']} | {_f(c['precision'])} | "
                f"{_f(c['recall'])} | {_f(c['f1'])} | {_f(c['recall_visible'])} | {_f(c['length_precision'])} | "
                f"{_f(c['length_recall'])} | {d['ms_per_image_median'] if cond == 'all' else ''} |"
            )
    return rows


def to_markdown(result: dict[str, Any]) -> str:
    r = result["rule"]
    lines = [
        "# Line detection against the exact 2D GT",
        "",
        f"Every {result['stride']}th frame, camera(s) {', '.join(result['cameras'])}; "
        f"{len(result['sequences'])} sequence(s). Rule ({r['doc']}): a detection is a true positive when both "
        f"ends lie within {r['px']:g} px of a GT segment's line, within {r['max_deg']:g} deg of its direction and "
        f"{100 * r['min_overlap']:g} % of it inside the segment, one-to-one by overlap; GT shorter than "
        f"{r['min_gt_length']:g} px is ignored. len P / len R: share of detected / GT length within "
        f"{r['px']:g} px of the other set. R vis: recall over the GT visible in the condition.",
        "",
        *table_rows(result),
        "",
    ]
    for name, c in result["comparison"].items():
        verdict = "beats" if c["beats_reference"] else "does not beat"
        lines.append(f"- `{name}` {verdict} `{c['reference']}` on segment F1 in every condition and overall.")
    return "\n".join(lines) + "\n"


def _tile(p: Preview, name: str) -> np.ndarray:
    h, w = p.image.shape
    s = TILE_W / w
    img = cv2.cvtColor(
        cv2.resize(p.image, (TILE_W, int(round(h * s))), interpolation=cv2.INTER_AREA), cv2.COLOR_GRAY2BGR
    )
    img = (img * 0.7).astype(np.uint8)  # dimmed, so the lines stand out

    def draw(segs: np.ndarray, colour: tuple[int, int, int]) -> None:
        for x1, y1, x2, y2 in np.rint((segs + 0.5) * s * 16).astype(np.int64):
            cv2.line(img, (int(x1), int(y1)), (int(x2), int(y2)), colour, 1, cv2.LINE_AA, 4)

    draw(p.gt, (0, 200, 0))
    draw(p.detections.get(name, np.zeros((0, 4))), (0, 0, 255))
    label = f"{name}: {p.label} ({len(p.detections.get(name, []))} det, {len(p.gt)} GT)"
    cv2.putText(img, label, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def write_figure(path: Path, shown: list[Preview], names: list[str]) -> Path:
    """Rows = preview frames (one per condition), columns = detectors."""
    grid = np.vstack([np.hstack([_tile(p, n) for n in names]) for p in shown])
    ok, buf = cv2.imencode(".png", grid)
    if not ok:
        raise BenchError(f"{path}: PNG encoding failed")
    with atomic_path(path) as tmp:
        tmp.write_bytes(buf.tobytes())
    return path
