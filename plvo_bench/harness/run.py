"""Run one VO method on one sequence and write a self-contained RUN_DIR; re-evaluate it.

RUN_DIR layout (every file written atomically: a hidden temporary name, then ``os.replace``)::

    run.json          what was run: method, mode, mask, sequence path/name, condition, config
    trajectory.tum    estimated T_world_left, TUM 't x y z qx qy qz qw'
    trajectory.kitti  the same poses, KITTI 3x4 rows
    gt.tum            GT T_world_left at the same timestamps
    metrics.json      ATE/RPE, matching totals, tracking, timings, FPS, versions (+ run.json)
    frames.csv        one row per frame: D/M, precision/recall, inliers, timings, status, APE
    ape.csv           APE time series (t, error_m)
    matches/NNNNNN.npz  the FrameRecord of frame NNNNNN (keypoints, segments, matches, ...)

``eval_run`` recomputes metrics.json / frames.csv / ape.csv from the saved files and the
sequence (for the GT depth, poses and 2D lines), so metrics can change without rerunning VO.
"""
from __future__ import annotations

import csv
import json
import logging
import re
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..atomic import atomic_path
from ..errors import PlvoError
from ..fingerprint import fingerprint, package_version
from ..eval import matching as mt
from ..eval import trajectory as tr
from ..gt.visibility import VISIBLE_CONTRAST, is_visible
from ..scenario import CONDITION_KINDS
from ..vo.types import FrameRecord, VOResult

MODES = ("points", "lines", "both")
MASKS = ("none", "gt")
SCHEMA = 1
DEFAULT_OUT = Path("out") / "runs"
log = logging.getLogger(__name__)


class RunError(PlvoError):
    pass


# ----------------------------------------------------------------------------- atomic io

def _atomic(path: Path, write: Callable[[Any], None], binary: bool = False) -> None:
    with atomic_path(path) as tmp, open(tmp, "wb" if binary else "w", newline=None if binary else "") as fh:
        write(fh)


def write_json(path: Path, obj: dict) -> None:
    _atomic(path, lambda fh: json.dump(_jsonable(obj), fh, indent=2, sort_keys=False))


def _jsonable(o: Any) -> Any:
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return None if not np.isfinite(o) else float(o)
    if isinstance(o, float) and not np.isfinite(o):
        return None
    if isinstance(o, Path):
        return str(o)
    return o


def read_json(path: Path) -> dict:
    p = Path(path)
    if not p.is_file():
        raise RunError(f"{p}: missing (expected a JSON file written by 'plvo-bench run')")
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise RunError(f"{p}: not valid JSON ({e})") from e


def _write_trajectory(path: Path, kind: str, ts: np.ndarray, poses: np.ndarray) -> None:
    """TUM / KITTI through the dataset layer's (atomic, round-trip exact) writers."""
    from ..dataset import formats

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    if kind == "tum":
        formats.write_tum(path, ts, poses)
    else:
        formats.write_kitti(path, poses)


# ----------------------------------------------------------------------------- sequence

def open_sequence(path: str | Path):
    """The dataset reader's ``Sequence.open`` with errors that name the path."""
    p = Path(path)
    if not p.exists():
        raise RunError(f"{p}: sequence directory not found")
    if not p.is_dir():
        raise RunError(f"{p}: not a directory (expected a sequence written by 'plvo-bench render')")
    from ..dataset.reader import Sequence

    try:
        return Sequence.open(p)
    except PlvoError:
        raise
    except Exception as e:  # reader bugs or foreign dirs: still one clear line
        raise RunError(f"{p}: not a readable sequence ({type(e).__name__}: {e})") from e


def _manifest(seq: Any) -> dict | None:
    try:
        man = getattr(seq, "manifest", None)
    except (PlvoError, OSError):  # a sequence without a readable manifest: use the dir name
        return None
    return man if isinstance(man, dict) else None


def condition_of(sequence_dir: str | Path, seq: Any = None) -> str:
    """Condition name: the sequence manifest's ``condition`` if any, else a known condition
    kind found in the directory name (``..._fog``), else the directory name itself."""
    p = Path(sequence_dir)
    cands: list[Any] = [getattr(seq, "condition", None)]
    man = _manifest(seq)
    if man is not None:
        cands.append(man.get("condition"))
    for name in ("manifest.json", "sequence.json"):
        f = p / name
        if f.is_file():
            try:
                cands.append(json.loads(f.read_text(encoding="utf-8")).get("condition"))
            except (ValueError, AttributeError, OSError):  # garbage: fall back to the dir name
                pass
    for c in cands:
        if isinstance(c, dict):
            c = c.get("name") or c.get("kind")
        if isinstance(c, str) and c:
            return c
    tokens = re.split(r"[^a-z0-9]+", p.name.lower())
    for kind in CONDITION_KINDS:
        if kind in tokens:
            return kind
    return p.name


# ----------------------------------------------------------------------------- checks before work

def check_sequence(seq: Any, path: str | Path, verify: bool = True) -> None:
    """A VO run needs at least 2 frames; ``verify`` also checks every checksum and the
    manifest of an on-disk sequence (cached, see ``dataset.reader.verify_sequence``).
    In-memory sources (synthetic drives, test fakes) have nothing to verify."""
    from ..dataset.reader import Sequence, verify_sequence

    n = len(seq)
    if n < 2:
        raise RunError(f"{path}: the sequence has {n} frame(s); a VO run needs at least 2")
    if verify and isinstance(seq, Sequence):
        t0 = time.perf_counter()
        k = verify_sequence(seq)
        log.debug("%s: %d files verified in %.2f s", path, k, time.perf_counter() - t0)


def _check_records_fit(run_dir: Path, records: list[FrameRecord], sequence: Any) -> None:
    if sequence is None:
        return
    top = max(max(r.index, ref_index(r)) for r in records)
    if top >= len(sequence):
        raise RunError(f"{run_dir}: the run has frames up to {top} but its sequence has only "
                       f"{len(sequence)} frames (re-rendered shorter?); rerun the method on it")


def _sequence_fingerprint(seq: Any) -> str:
    """What the sequence is: its manifest's scenario, condition and file checksums, or,
    for a source without a manifest, its timestamps and GT poses."""
    man = _manifest(seq)
    if man is not None:
        return fingerprint({k: man.get(k) for k in ("scenario", "condition", "condition_params", "files")})
    return fingerprint({"timestamps": np.asarray(seq.timestamps, np.float64),
                        "poses_left": np.asarray(seq.poses_left, np.float64)})


def _method_fingerprint(method: str, mode: str, mask: str, config: dict | None) -> str:
    from ..vo.methods import MethodError, get_method

    try:
        spec: dict = get_method(method).to_dict()
    except MethodError:  # external peers and caller-supplied runners: the name is all we know
        spec = {"name": method}
    # config may hold arbitrary objects: hash their JSON form, repr for the rest
    plain = json.loads(json.dumps(_jsonable(config or {}), default=repr))
    return fingerprint({"spec": spec, "mode": mode, "mask": mask, "config": plain})


def run_fingerprint(seq: Any, method: str, mode: str, mask: str, config: dict | None = None) -> dict:
    """{"value": hash of the parts, "parts": {sequence, method, version}} of one run."""
    parts = {"sequence": _sequence_fingerprint(seq), "method": _method_fingerprint(method, mode, mask, config),
             "version": package_version()}
    return {"value": fingerprint(parts), "parts": parts}


def _stored_fingerprint(run_json: Path) -> dict:
    fp = read_json(run_json).get("fingerprint")
    return fp if isinstance(fp, dict) else {}


def check_resume(run_dir: str | Path, fp: dict, force: bool = False) -> None:
    """Refuse to reuse RUN_DIR when it holds a run of another configuration."""
    f = Path(run_dir) / "run.json"
    if force or not f.is_file():
        return
    old = _stored_fingerprint(f)
    if old.get("value") == fp["value"]:
        return
    before = old.get("parts") if isinstance(old.get("parts"), dict) else {}
    changed = [k for k in fp["parts"] if before.get(k) != fp["parts"][k]] if before else []
    why = (f"its {', '.join(changed)} changed" if changed
           else "it has no config fingerprint (written by an older plvo-bench)")
    raise RunError(f"{run_dir}: holds a run of another configuration ({why}); "
                   "use --force to overwrite it, or another --out")


def _check_same_sequence(run_dir: Path, meta: dict, sequence: Any) -> None:
    old = (meta.get("fingerprint") or {}).get("parts", {}) if isinstance(meta.get("fingerprint"), dict) else {}
    if "sequence" in old and old["sequence"] != _sequence_fingerprint(sequence):
        raise RunError(f"{run_dir}: the sequence {meta.get('sequence')} changed since this run was made "
                       "(another scenario, condition or files); rerun the method, or use --force to "
                       "evaluate the old run against it anyway")


# ----------------------------------------------------------------------------- records io

_ARRAYS = ("kpts_prev", "kpts_cur", "point_matches", "lines_prev", "lines_cur", "line_matches")
_INTS = ("index", "n_point_inliers", "n_line_inliers", "n_stereo_points", "n_stereo_lines")
# arrays added later: records written before them load with the dataclass default
_OPTIONAL_ARRAYS = ("lines3d_idx", "lines3d_cur")


def save_record(path: Path, rec: FrameRecord) -> None:
    data = {k: np.asarray(getattr(rec, k)) for k in _ARRAYS + _OPTIONAL_ARRAYS}
    for k in ("point_scores", "line_scores"):
        if getattr(rec, k) is not None:
            data[k] = np.asarray(getattr(rec, k))
    for k in _INTS:
        data[k] = np.int64(getattr(rec, k))
    data["timestamp"] = np.float64(rec.timestamp)
    data["status"] = np.str_(rec.status)
    data["timings"] = np.str_(json.dumps(rec.timings))
    data["ref_index"] = np.int64(-1 if rec.ref_index is None else rec.ref_index)
    _atomic(path, lambda fh: np.savez_compressed(fh, **data), binary=True)


def load_record(path: Path) -> FrameRecord:
    try:
        with np.load(path, allow_pickle=False) as z:
            kw = {k: z[k] for k in _ARRAYS}
            kw.update({k: z[k] for k in _OPTIONAL_ARRAYS if k in z.files})
            for k in ("point_scores", "line_scores"):
                kw[k] = z[k] if k in z.files else None
            for k in _INTS:
                kw[k] = int(z[k])
            ref = int(z["ref_index"]) if "ref_index" in z.files else -1
            return FrameRecord(timestamp=float(z["timestamp"]), status=str(z["status"]),
                               timings=json.loads(str(z["timings"])),
                               ref_index=None if ref < 0 else ref, **kw)
    except (OSError, KeyError, ValueError) as e:
        raise RunError(f"{path}: not a frame record ({e})") from e


def load_records(run_dir: Path) -> list[FrameRecord]:
    d = Path(run_dir) / "matches"
    files = sorted(d.glob("*.npz")) if d.is_dir() else []
    if not files:
        raise RunError(f"{d}: no per-frame match files (matches/NNNNNN.npz)")
    return [load_record(f) for f in files]


# ----------------------------------------------------------------------------- evaluation

def ref_index(rec: FrameRecord) -> int:
    """Frame the record's *_prev arrays belong to: the VO's reference (previous frame or
    keyframe), index - 1 when the record does not say."""
    return rec.index - 1 if rec.ref_index is None else int(rec.ref_index)


def frame_gt(rec: FrameRecord, prev_frame: Any, cur_frame: Any, intr: Any):
    """GT of one record: (proj, valid) of prev keypoints in cur, GT line ids of prev / cur
    segments; all None when a frame is missing (no GT for this pair)."""
    return _frame_gt(rec, prev_frame, cur_frame, intr)[:4]


def _line_gt(segments: np.ndarray, frame: Any) -> tuple[np.ndarray, np.ndarray | None]:
    """GT line id per detected segment of a frame's left image, and whether the GT segment
    it lies on is visible in this condition (None: the sequence stores no line contrast)."""
    gt = frame.lines_left
    idx = mt.assign_line_segments(segments, gt.segments)
    ids = mt.segment_line_ids(idx, gt.line_id)
    contrast = getattr(frame, "contrast_left", None)
    if contrast is None:
        return ids, None
    return ids, mt.detection_visibility(idx, is_visible(contrast))


def _frame_gt(rec: FrameRecord, prev_frame: Any, cur_frame: Any, intr: Any):
    """frame_gt plus the visibility of the prev / cur segments' GT lines (or None)."""
    if prev_frame is None or cur_frame is None or rec.index == 0:
        return None, None, None, None, None, None
    if len(rec.kpts_prev):
        proj, valid = mt.reproject_points(
            rec.kpts_prev, prev_frame.depth_left, prev_frame.T_world_left, intr,
            cur_frame.depth_left, cur_frame.T_world_left,
            ignore_mask_prev=getattr(prev_frame, "dynamic_mask_left", None))
    else:
        proj, valid = np.zeros((0, 2)), np.zeros(0, bool)
    lp, lc = getattr(prev_frame, "lines_left", None), getattr(cur_frame, "lines_left", None)
    if lp is None or lc is None:  # a source without 2D line GT: line counts only
        return proj, valid, None, None, None, None
    ids_p, vis_p = _line_gt(rec.lines_prev, prev_frame)
    ids_c, vis_c = _line_gt(rec.lines_cur, cur_frame)
    return proj, valid, ids_p, ids_c, vis_p, vis_c


def frame_match_stats(rec: FrameRecord, prev_frame: Any = None, cur_frame: Any = None,
                      intr: Any = None) -> tuple[mt.MatchStats, mt.MatchStats]:
    """Point and line stats of one record; GT parts need both frames (else counts only).
    Line stats include the recall over visible lines when both frames carry contrast."""
    proj, valid, ids_p, ids_c, vis_p, vis_c = _frame_gt(rec, prev_frame, cur_frame, intr)
    ps = mt.point_match_stats(rec.kpts_prev, rec.kpts_cur, rec.point_matches, proj, valid)
    ls = mt.line_match_stats(len(rec.lines_prev), len(rec.lines_cur), rec.line_matches, ids_p, ids_c,
                             vis_p, vis_c)
    return ps, ls


def frame_match_labels(rec: FrameRecord, prev_frame: Any, cur_frame: Any,
                       intr: Any) -> tuple[np.ndarray, np.ndarray]:
    """Per-match GT labels (1 correct, 0 wrong, -1 ignored) of points and lines."""
    proj, valid, ids_p, ids_c = frame_gt(rec, prev_frame, cur_frame, intr)
    pl = (np.full(len(rec.point_matches), -1, np.int8) if proj is None
          else mt.point_match_labels(rec.kpts_cur, rec.point_matches, proj, valid))
    ll = (np.full(len(rec.line_matches), -1, np.int8) if ids_p is None
          else mt.line_match_labels(rec.line_matches, ids_p, ids_c))
    return pl, ll


def frame_stereo_lines(rec: FrameRecord, cur_frame: Any, lines3d: Any) -> dict:
    """Stereo line metrics of one frame: stereo ratio (triangulated / detected left lines)
    and, for triangulated lines whose segment carries a GT line id, the distances (m) of
    their 3D endpoints to the GT 3D line (both in the left camera frame).
    ``lines3d``: the sequence's world-frame ``LineSet`` at this frame, or None (no GT)."""
    n, k = len(rec.lines_cur), len(rec.lines3d_idx)
    out = {"n_left": n, "n_stereo": k, "stereo_ratio": k / n if n else None, "n_eval": 0, "errors": None}
    lc = getattr(cur_frame, "lines_left", None)
    if lines3d is None or lc is None or k == 0:
        return out
    ids = mt.assign_line_ids(rec.lines_cur[rec.lines3d_idx], lc.segments, lc.line_id)
    pos = {int(g): i for i, g in enumerate(np.asarray(lines3d.line_id).tolist())}
    sel = np.array([i for i, g in enumerate(ids.tolist()) if g in pos], np.int64)
    if len(sel) == 0:
        return {**out, "errors": np.zeros(0)}
    from ..conventions import invert

    T = invert(np.asarray(cur_frame.T_world_left, np.float64))
    gw = np.asarray(lines3d.endpoints, np.float64)[[pos[int(g)] for g in ids[sel]]]  # (E, 2, 3) world
    gc = gw @ T[:3, :3].T + T[:3, 3]
    tri = np.asarray(rec.lines3d_cur, np.float64)[sel]
    e = mt.point_line_distance(tri, gc[:, None, 0, :], gc[:, None, 1, :]).reshape(-1)
    return {**out, "n_eval": int(len(sel)), "errors": e}


def _lines3d_at(sequence: Any, i: int):
    try:
        return sequence.lines3d_at(i)
    except (PlvoError, OSError):  # a sequence without 3D line GT: ratios only
        return None


def _stereo_summary(per_frame: list[dict], gt: bool) -> dict:
    n = sum(f["n_left"] for f in per_frame)
    k = sum(f["n_stereo"] for f in per_frame)
    errs = [f["errors"] for f in per_frame if f["errors"] is not None and len(f["errors"])]
    e = np.concatenate(errs) if errs else np.zeros(0)
    stat = (lambda f: float(f(e)) if len(e) else None)  # noqa: E731
    return {"n_left": int(n), "n_stereo": int(k), "stereo_ratio": k / n if n else None,
            "gt_evaluated": gt, "n_eval_lines": int(sum(f["n_eval"] for f in per_frame)),
            "err_mean_m": stat(np.mean), "err_median_m": stat(np.median),
            "err_rmse_m": float(np.sqrt(np.mean(e ** 2))) if len(e) else None,
            "err_below_10cm_pct": float(100.0 * np.mean(e <= 0.1)) if len(e) else None,
            "error": "distance of triangulated 3D endpoints to the GT 3D line, left camera frame"}


def _frame_total_s(rec: FrameRecord) -> float | None:
    if not rec.timings:
        return None
    return float(rec.timings.get("total", sum(rec.timings.values())))


def _versions() -> dict:
    from importlib import metadata

    out = {}
    for name in ("plvo-bench", "numpy", "scipy", "opencv-contrib-python-headless", "evo",
                 "torch", "mitsuba", "matplotlib"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return out


def evaluate_records(records: list[FrameRecord], gt_traj, est_traj, sequence: Any = None,
                     align: str = "none", progress: bool = False) -> tuple[dict, list[dict], dict]:
    """(metrics, frame rows, APE series) from records + trajectories (+ sequence for GT)."""
    traj = tr.evaluate_trajectory(gt_traj, est_traj, align=align)
    series = traj.pop("ape_series")
    ape_at = dict(zip(np.round(series["timestamps"], 9).tolist(), series["errors"].tolist()))
    intr = getattr(sequence, "intrinsics", None) or getattr(getattr(sequence, "rig", None), "intrinsics", None)
    it = records
    if progress:
        from tqdm import tqdm

        it = tqdm(records, desc="eval", unit="frame")
    rows, pts, lns, stereo = [], [], [], []
    has_l3d = sequence is not None and hasattr(sequence, "lines3d_at")
    cache: dict[int, Any] = {}  # frames are read in order; the reference is recent

    def frame(i: int):
        if i not in cache:
            cache[i] = sequence.frame(i)
            for k in sorted(cache)[:-4]:
                if k != i:  # a keyframe reference can be older than the newest four
                    del cache[k]
        return cache[i]

    for rec in it:
        cur_frame = prev_frame = None
        if sequence is not None:
            prev_frame = frame(ref_index(rec)) if rec.index > 0 else None
            cur_frame = frame(rec.index)
        ps, ls = frame_match_stats(rec, prev_frame, cur_frame, intr)
        sl = frame_stereo_lines(rec, cur_frame, _lines3d_at(sequence, rec.index) if has_l3d else None)
        stereo.append(sl)
        if rec.index > 0:  # frame 0 has nothing to match against (Table II counts pairs)
            pts.append(ps)
            lns.append(ls)
        row = {"index": rec.index, "ref_index": ref_index(rec) if rec.index > 0 else "",
               "timestamp": rec.timestamp, "status": rec.status, "tracked": int(rec.tracked)}
        for pre, s in (("pt", ps), ("ln", ls)):
            d = s.to_dict()
            row.update({f"{pre}_D": d["detections"], f"{pre}_M": d["matches"],
                        f"{pre}_evaluable": d["evaluable"], f"{pre}_correct": d["correct"],
                        f"{pre}_gt_pairs": d["gt_pairs"], f"{pre}_recalled": d["recalled"],
                        f"{pre}_precision": d["precision"], f"{pre}_recall": d["recall"]})
        lv = ls.to_dict()
        row.update(ln_gt_pairs_visible=lv["gt_pairs_visible"], ln_recalled_visible=lv["recalled_visible"],
                   ln_recall_visible=lv["recall_visible"])
        row.update(n_point_inliers=rec.n_point_inliers, n_line_inliers=rec.n_line_inliers,
                   n_stereo_points=rec.n_stereo_points, n_stereo_lines=rec.n_stereo_lines,
                   ape_m=ape_at.get(round(rec.timestamp, 9)),
                   ln_stereo_ratio=sl["stereo_ratio"], ln3d_n_eval=sl["n_eval"],
                   ln3d_err_median_m=(float(np.median(sl["errors"])) if sl["errors"] is not None
                                      and len(sl["errors"]) else None))
        row.update({f"t_{k}": v for k, v in sorted(rec.timings.items())})
        rows.append(row)
    stages = sorted({k for r in records for k in r.timings})
    mean_t = {k: float(np.mean([r.timings[k] for r in records if k in r.timings])) for k in stages}
    totals = [t for t in (_frame_total_s(r) for r in records[1:]) if t is not None]
    metrics = {
        "trajectory": traj,
        "matching": {"points": mt.total(pts).to_dict(), "lines": mt.total(lns).to_dict(),
                     "gt_evaluated": sequence is not None, "n_pairs": len(pts),
                     "thresholds": {"point_px": mt.POINT_PX, "line_px": mt.LINE_PX,
                                    "line_deg": mt.LINE_DEG, "line_overlap": mt.LINE_OVERLAP,
                                    "line_visible_contrast": VISIBLE_CONTRAST}},
        "stereo_lines": _stereo_summary(stereo, has_l3d),
        "tracking": {"n_frames": len(records),
                     "frames_tracked_pct": 100.0 * float(np.mean([r.tracked for r in records])),
                     "n_fallback": int(sum(r.status == "fallback" for r in records))},
        "timing": {"mean_stage_s": mean_t,
                   "mean_frame_s": float(np.mean(totals)) if totals else None,
                   "fps": float(1.0 / np.mean(totals)) if totals and np.mean(totals) > 0 else None},
    }
    return metrics, rows, series


def _write_frames_csv(path: Path, rows: list[dict]) -> None:
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]

    def w(fh):
        wr = csv.DictWriter(fh, fieldnames=keys)
        wr.writeheader()
        for r in rows:
            wr.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in keys})

    _atomic(path, w)


def _write_ape_csv(path: Path, series: dict) -> None:
    def w(fh):
        fh.write("timestamp,ape_m\n")
        for t, e in zip(series["timestamps"], series["errors"]):
            fh.write(f"{t:.9f},{e:.9f}\n")

    _atomic(path, w)


def _finish(run_dir: Path, meta: dict, records, sequence, align: str, progress: bool) -> dict:
    gt = tr.read_tum(run_dir / "gt.tum")
    est = tr.read_tum(run_dir / "trajectory.tum")
    metrics, rows, series = evaluate_records(records, gt, est, sequence, align, progress)
    full = {"schema": SCHEMA, **meta, **metrics, "versions": _versions()}
    _write_frames_csv(run_dir / "frames.csv", rows)
    _write_ape_csv(run_dir / "ape.csv", series)
    write_json(run_dir / "metrics.json", full)
    return _jsonable(full)


def write_run(result: VOResult, sequence: Any, sequence_dir: str | Path, out: str | Path,
              wall_s: float | None = None, align: str = "none", progress: bool = True,
              fingerprint: dict | None = None) -> Path:
    """Write RUN_DIR for a finished VO run and evaluate it."""
    run_dir = Path(out)
    run_dir.mkdir(parents=True, exist_ok=True)
    seq_dir = Path(sequence_dir).resolve()
    ts = np.asarray(result.timestamps, np.float64)
    est = np.asarray(result.T_world_left, np.float64)
    gt_ts = np.asarray(sequence.timestamps, np.float64)
    gt_poses = np.asarray(sequence.poses_left, np.float64)
    if len(est) != len(ts):
        raise RunError(f"VO result has {len(est)} poses but {len(ts)} timestamps")
    meta = {"method": result.method, "mode": result.mode, "mask": result.mask,
            "sequence": str(seq_dir), "sequence_name": sequence_name(seq_dir, sequence),
            "condition": condition_of(seq_dir, sequence), "align": align,
            "n_frames": int(len(ts)), "vo_wall_s": wall_s, "config": result.config}
    if fingerprint is not None:
        meta["fingerprint"] = fingerprint
    write_json(run_dir / "run.json", meta)
    _write_trajectory(run_dir / "trajectory.tum", "tum", ts, est)
    _write_trajectory(run_dir / "trajectory.kitti", "kitti", ts, est)
    _write_trajectory(run_dir / "gt.tum", "tum", gt_ts, gt_poses)
    mdir = run_dir / "matches"
    for old in mdir.glob("*.npz") if mdir.is_dir() else []:
        old.unlink()  # a rerun into the same dir must not keep frames of the old run
    for rec in result.records:
        save_record(mdir / f"{rec.index:06d}.npz", rec)
    _finish(run_dir, meta, result.records, sequence, align, progress)
    return run_dir


def _check_run_args(method: str, mode: str, mask: str, registry: bool = True) -> None:
    if mode not in MODES:
        raise RunError(f"mode: expected one of {', '.join(MODES)}, got {mode!r}")
    if mask not in MASKS:
        raise RunError(f"mask: expected one of {', '.join(MASKS)}, got {mask!r}")
    if not isinstance(method, str) or not method:
        raise RunError(f"method: expected a method name, got {method!r}")
    if not registry:  # a caller-supplied runner knows its own methods
        return
    from ..vo.methods import list_methods

    names = list_methods()
    if method not in names:
        known = sorted([*names, *EXTERNAL_METHODS])  # EXTERNAL_METHODS is defined below
        raise RunError(f"method: unknown method {method!r}; expected one of {', '.join(known)}")


def sequence_name(sequence_dir: str | Path, seq: Any = None) -> str:
    """'<sequence>/<condition>' for the dataset layout <root>/<sequence>/<condition>/."""
    p = Path(sequence_dir).resolve()
    man = _manifest(seq)
    name = man.get("sequence") if man is not None else None
    return f"{name or p.parent.name}/{p.name}"


def default_run_dir(sequence_dir: str | Path, method: str, mode: str, mask: str) -> Path:
    from ..paths import ensure_under

    slug = sequence_name(sequence_dir).replace("/", "__").replace("+", "-")
    rd = DEFAULT_OUT / f"{slug}__{method.replace('+', '-')}__{mode}__mask-{mask}"
    ensure_under(DEFAULT_OUT, rd, "default run folder")  # the slug comes from a manifest
    return rd


# External peers: method name -> ("module:function" with run_method's runner signature,
# note for 'plvo-bench methods'). Imported lazily: a peer's optional dependency is needed
# only when that peer runs.
EXTERNAL_METHODS: dict[str, tuple[str, str]] = {
    "orbslam3": ("plvo_bench.harness.orbslam:orbslam3_runner",
                 "ORB-SLAM3 stereo (external peer; GPL-3.0 optional extra 'pyorbslam3', run in a "
                 "subprocess; vocabulary trained by 'plvo-bench orb-vocab', NOT the stock ORBvoc.txt)"),
}


def external_runner(method: str) -> Callable[..., VOResult] | None:
    """The runner of an external peer method, None for plvo-bench's own VO methods."""
    if method not in EXTERNAL_METHODS:
        return None
    import importlib

    mod, fn = EXTERNAL_METHODS[method][0].split(":")
    return getattr(importlib.import_module(mod), fn)


def run_method(method: str, sequence_dir: str | Path, mode: str = "both", mask: str = "none",
               out: str | Path | None = None, config: dict | None = None, *,
               runner: Callable[..., VOResult] | None = None, align: str = "none",
               progress: bool = True, verify: bool = True, force: bool = False) -> Path:
    """Run ``method`` on the sequence, write RUN_DIR (see module doc) and return its path.

    ``runner`` defaults to the peer's runner for an external method
    (:data:`EXTERNAL_METHODS`), else ``plvo_bench.vo.run_vo`` (same signature). Before the
    VO starts the sequence is checked (``verify``: checksums too, see :func:`check_sequence`)
    and an existing RUN_DIR of another configuration is refused unless ``force``."""
    if runner is None:
        runner = external_runner(method)
    _check_run_args(method, mode, mask, registry=runner is None)
    seq = open_sequence(sequence_dir)
    check_sequence(seq, sequence_dir, verify)
    run_dir = Path(out) if out is not None else default_run_dir(sequence_dir, method, mode, mask)
    fp = run_fingerprint(seq, method, mode, mask, config)
    check_resume(run_dir, fp, force)
    if runner is None:
        from ..vo import run_vo as runner  # type: ignore[attr-defined,no-redef]
    t0 = time.perf_counter()
    try:
        result = runner(seq, method, mode, mask, config=config, progress=progress)
    except KeyError as e:  # registries that raise KeyError still give one clear line
        raise RunError(f"method {method!r}: {e}") from e
    wall = time.perf_counter() - t0
    return write_run(result, seq, sequence_dir, run_dir, wall_s=wall, align=align, progress=progress,
                     fingerprint=fp)


def eval_run(run_dir: str | Path, sequence: Any = None, align: str | None = None,
             progress: bool = True, verify: bool = True, force: bool = False) -> dict:
    """Recompute metrics from RUN_DIR's files (+ the sequence named in run.json) and
    rewrite metrics.json, frames.csv and ape.csv. Returns the metrics dict.

    The sequence is checked first (``verify``: checksums too); one that no longer is the
    sequence the run was made on (another fingerprint) is refused unless ``force``."""
    d = Path(run_dir)
    if not d.is_dir():
        raise RunError(f"{d}: run directory not found")
    meta = read_json(d / "run.json")
    for key in ("method", "mode", "mask", "sequence"):
        if key not in meta:
            raise RunError(f"{d / 'run.json'}: key '{key}' missing")
    records = load_records(d)
    if sequence is None:
        sequence = open_sequence(meta["sequence"])
        check_sequence(sequence, meta["sequence"], verify)
    _check_records_fit(d, records, sequence)
    if not force:
        _check_same_sequence(d, meta, sequence)
    if align is not None:
        meta["align"] = align
    return _finish(d, meta, records, sequence, meta.get("align", "none"), progress)


# ----------------------------------------------------------------------------- CLI

def register(subparsers) -> None:
    p = subparsers.add_parser("run", help="run a VO method on a sequence, write a run dir")
    p.add_argument("method")
    p.add_argument("sequence", type=Path)
    p.add_argument("--mode", choices=MODES, default="both")
    p.add_argument("--mask", choices=MASKS, default="none")
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--align", choices=tr.ALIGNMENTS, default="none")
    _add_check_flags(p, "overwrite a run dir that holds a run of another configuration")
    p.set_defaults(func=lambda a: print(run_method(a.method, a.sequence, a.mode, a.mask, a.out,
                                                   align=a.align, verify=not a.no_verify, force=a.force)))
    e = subparsers.add_parser("eval", help="recompute the metrics of a run dir")
    e.add_argument("run_dir", type=Path)
    e.add_argument("--align", choices=tr.ALIGNMENTS, default=None)
    _add_check_flags(e, "evaluate even if the sequence changed since the run")
    e.set_defaults(func=lambda a: print(_summary(eval_run(a.run_dir, align=a.align, verify=not a.no_verify,
                                                          force=a.force))))
    m = subparsers.add_parser("methods", help="list the VO methods 'run' accepts")
    m.set_defaults(func=lambda a: print(_methods_text()))


def _add_check_flags(p, force_help: str) -> None:
    p.add_argument("--no-verify", action="store_true",
                   help="skip the sequence checksum check (it is cached, so only the first run pays)")
    p.add_argument("--force", action="store_true", help=force_help)


def _methods_text() -> str:
    from ..vo.methods import list_methods

    rows = {**list_methods(), **{n: note for n, (_, note) in EXTERNAL_METHODS.items()}}
    return "\n".join(f"{n:24s} {d}" for n, d in sorted(rows.items()))


def _summary(m: dict) -> str:
    ate = m["trajectory"]["ate"]
    p, l = m["matching"]["points"], m["matching"]["lines"]
    return (f"{m['method']} {m['mode']} {m['condition']}: ATE rmse {ate['rmse']:.4f} m "
            f"(align {m['trajectory']['align']}), points D {p['detections']} M {p['matches']}, "
            f"lines D {l['detections']} M {l['matches']}, tracked "
            f"{m['tracking']['frames_tracked_pct']:.1f} %")
