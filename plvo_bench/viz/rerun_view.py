"""Interactive view of a sequence or a run as a rerun.io recording (``.rrd``, viewable offline).

``view(path, out_rrd, spawn)`` logs, on the timelines ``frame`` (index) and ``time`` (the
sequence timestamp):

``images/left|right``                 the rendered 8-bit images (PNG bytes as stored)
``images/left|right/gt_lines``        the frame's 2D GT line segments (LineStrips2D), by line id
``images/left/point_matches``         run only: each temporal point match, reference -> current
                                      keypoint, green correct / red wrong / grey not evaluable
``images/left/line_matches``          run only: the current segment of each matched line, same colours
``world/gt_lines``                    the static 3D GT lines (LineStrips3D, world frame, static)
``world/gt_lines_dynamic``            lines of moving objects, where they are at the frame
``world/trajectory/gt``               the GT left-camera path (static), and for a run
``world/trajectory/estimate``         the estimated path (static)
``world/camera``                      the GT left camera at the frame (Transform3D + Pinhole, OpenCV
                                      RDF axes), with its image
``metrics/<column>``                  run: every numeric per-frame column of frames.csv; sequence:
                                      the GT line count and the speed (Scalars time series)

World frame z up and camera frames as in :mod:`plvo_bench.conventions`. Open the file offline
with ``rerun FILE.rrd`` (the ``rerun`` command of rerun-sdk, extra ``viewer``).
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import rerun as rr

from ..atomic import atomic_path
from ..dataset.reader import Sequence, open_sequence
from ..errors import PlvoError
from ..eval import trajectory as tr
from ..eval.frames import frame_match_labels, ref_index
from ..paths import recorded_path
from ..vo.records import MATCHES_DIR, load_records
from ..vo.types import FrameRecord

APP_ID = "plvo-bench"
LABEL_COLORS = {1: (40, 200, 80), 0: (230, 50, 40), -1: (150, 150, 150)}  # correct, wrong, not evaluable
GT_LINE_COLOR = (255, 200, 0)
RUN_VIEW = "view.rrd"  # default file of a run (a sequence folder is checksummed: never written into)


class ViewError(PlvoError):
    pass


# ----------------------------------------------------------------------------- inputs


def _is_run(p: Path) -> bool:
    return (p / "run.json").is_file()


def _run_meta(run: Path) -> dict:
    try:
        meta = json.loads((run / "run.json").read_text())
    except (OSError, ValueError) as e:
        raise ViewError(f"{run / 'run.json'}: not readable JSON ({e})") from e
    if not isinstance(meta, dict) or not isinstance(meta.get("sequence"), str):
        raise ViewError(f"{run / 'run.json'}: key 'sequence' missing (not a run folder of 'plvo-bench run')")
    return meta


def _frames_csv(run: Path) -> dict[int, dict[str, float]]:
    """frame index -> numeric columns of frames.csv (blank cells left out)."""
    f = run / "frames.csv"
    if not f.is_file():
        return {}
    out: dict[int, dict[str, float]] = {}
    with open(f, newline="") as fh:
        for row in csv.DictReader(fh):
            vals = {}
            for k, v in row.items():
                try:
                    vals[k] = float(v)
                except (TypeError, ValueError):
                    continue
            out[int(vals.get("index", len(out)))] = vals
    return out


# ----------------------------------------------------------------------------- logging


def _log_static(rec: rr.RecordingStream, seq: Sequence) -> None:
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    ls = seq.lines3d
    dyn = np.isin(ls.instance_id, seq.dynamic_ids)
    rec.log("world/gt_lines", rr.LineStrips3D(ls.endpoints[~dyn], colors=GT_LINE_COLOR, radii=0.02), static=True)
    rec.log("world/trajectory/gt", rr.LineStrips3D([seq.poses_left[:, :3, 3]], colors=(255, 255, 255)), static=True)
    K = seq.intrinsics
    rec.log(
        "world/camera",
        rr.Pinhole(image_from_camera=K.K, resolution=[K.width, K.height], camera_xyz=rr.ViewCoordinates.RDF),
        static=True,
    )


def _segments(seg: np.ndarray) -> np.ndarray:
    return np.asarray(seg, np.float64).reshape(-1, 2, 2)


def _log_frame(rec: rr.RecordingStream, seq: Sequence, i: int) -> None:
    lines = seq.lines(i)
    png = {cam: seq.layout.image(cam, i).read_bytes() for cam in ("left", "right")}
    for cam, gt in zip(("left", "right"), lines):
        rec.log(f"images/{cam}", rr.EncodedImage(contents=png[cam], media_type="image/png"))
        rec.log(
            f"images/{cam}/gt_lines",
            rr.LineStrips2D(_segments(gt.segments), colors=GT_LINE_COLOR, class_ids=gt.line_id % 65536),
        )
    P = seq.poses_left[i]
    rec.log("world/camera", rr.Transform3D(translation=P[:3, 3], mat3x3=P[:3, :3]))
    rec.log("world/camera/image", rr.EncodedImage(contents=png["left"], media_type="image/png"))
    ls = seq.lines3d_at(i)
    dyn = np.isin(ls.instance_id, seq.dynamic_ids)
    rec.log("world/gt_lines_dynamic", rr.LineStrips3D(ls.endpoints[dyn], colors=(255, 120, 0), radii=0.02))


def _colors(labels: np.ndarray) -> np.ndarray:
    return np.array([LABEL_COLORS[int(v)] for v in labels], np.uint8).reshape(-1, 3)


def _log_matches(rec: rr.RecordingStream, seq: Sequence, r: FrameRecord) -> None:
    pm, lm = np.asarray(r.point_matches).reshape(-1, 2), np.asarray(r.line_matches).reshape(-1, 2)
    if r.index > 0:
        pl, ll = frame_match_labels(r, seq.frame(ref_index(r)), seq.frame(r.index), seq.intrinsics)
    else:  # frame 0 matches nothing
        pl, ll = np.zeros(0, np.int8), np.zeros(0, np.int8)
    flow = np.stack([r.kpts_prev[pm[:, 0]], r.kpts_cur[pm[:, 1]]], axis=1) if len(pm) else np.zeros((0, 2, 2))
    rec.log("images/left/point_matches", rr.LineStrips2D(flow, colors=_colors(pl)))
    segs = _segments(r.lines_cur[lm[:, 1]]) if len(lm) else np.zeros((0, 2, 2))
    rec.log("images/left/line_matches", rr.LineStrips2D(segs, colors=_colors(ll), radii=1.0))


def _log_scalars(rec: rr.RecordingStream, values: dict[str, float]) -> None:
    for k, v in sorted(values.items()):
        if k not in ("index", "timestamp", "ref_index") and np.isfinite(v):
            rec.log(f"metrics/{k}", rr.Scalars([v]))


def _sequence_scalars(seq: Sequence, i: int) -> dict[str, float]:
    dt = np.diff(seq.timestamps)
    step = np.linalg.norm(np.diff(seq.poses_left[:, :3, 3], axis=0), axis=1)
    speed = float(step[i - 1] / dt[i - 1]) if i > 0 else float(step[0] / dt[0])
    return {"gt_lines_left": float(len(seq.lines(i)[0])), "speed_mps": speed}


def record(path: str | Path, out_rrd: str | Path) -> Path:
    """Log a sequence or run folder to ``out_rrd`` (written atomically); returns it."""
    p = Path(path)
    run = p if _is_run(p) else None
    seq = open_sequence(recorded_path(_run_meta(p)["sequence"], p) if run else p)  # relative to the run folder
    records = {r.index: r for r in load_records(run)} if run and (run / MATCHES_DIR).is_dir() else {}
    per_frame = _frames_csv(run) if run else {}
    out = Path(out_rrd)
    with atomic_path(out) as tmp:
        rec = rr.RecordingStream(APP_ID, recording_id=f"{p.resolve().parent.name}/{p.name}")  # no machine path
        rec.save(tmp)
        _log_static(rec, seq)
        if run:
            est = tr.read_tum(run / "trajectory.tum").positions_xyz
            rec.log("world/trajectory/estimate", rr.LineStrips3D([est], colors=(80, 160, 255)), static=True)
        for i in range(len(seq)):
            rec.set_time("frame", sequence=i)
            rec.set_time("time", duration=float(seq.timestamps[i]))
            _log_frame(rec, seq, i)
            if i in records:
                _log_matches(rec, seq, records[i])
            _log_scalars(rec, per_frame.get(i, {}) if run else _sequence_scalars(seq, i))
        rec.flush()
        rec.disconnect()
    return out


def default_rrd(path: str | Path) -> Path:
    """Where ``view`` writes without ``out_rrd``: ``RUN/view.rrd``; a sequence needs one given."""
    p = Path(path)
    if _is_run(p):
        return p / RUN_VIEW
    raise ViewError(f"{p}: a sequence folder is checksummed and never written into; give --rrd FILE")


def view(path: str | Path, out_rrd: str | Path | None = None, spawn: bool = False) -> Path:
    """Write the recording of a SEQUENCE or RUN folder; ``spawn`` opens it in the rerun viewer."""
    out = record(path, out_rrd if out_rrd is not None else default_rrd(path))
    if spawn:
        # the viewer binary ships in rerun-sdk; it reads the finished file, so it may outlive us
        subprocess.Popen([sys.executable, "-m", "rerun", str(out)], start_new_session=True, env=dict(os.environ))
    return out
