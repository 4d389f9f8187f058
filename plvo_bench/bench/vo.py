"""``plvo-bench bench vo``: VO frames/s per method on a rendered sequence, with a per-stage
breakdown, written to ``results/bench_vo.json``. ``plvo-bench bench matcher`` is handed to the
learned module's benchmark (``plvo_bench.learned.bench``) when it exists.

Frames are read once before timing (disk and PNG decoding are not VO work). Each method
runs once untimed over the first frames (warm-up: OpenCV allocations, first-call costs),
then over all frames; FPS = (frames - 1) / wall time of the timed pass excluding frame 0
(which has nothing to track), and per-stage medians come from the FrameRecord timings.

Stage times come from :mod:`plvo_bench.vo.pipeline`: ``detect`` / ``describe`` are work
summed over the pipeline's two threads (the worker does the left lines and the point
features, a frame ahead), so stages can add up to more than ``total``, which is wall-clock.
``target_serial`` times the target method with one thread; ``target_idle_2core_estimate``
derives from serial timings what an otherwise idle 2-core machine would reach.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from ..dataset.cache import entry_label
from ..dataset.identity import sequence_identity
from ..dataset.reader import open_sequence
from ..errors import PlvoError
from ..provenance import RESULTS, machine_info, write_result
from ..runs.runner import sequence_name
from ..vo import run_vo
from ..vo.methods import get_method
from ..vo.pipeline import StereoVO

DEFAULT_METHODS = ("orb+lsd-lbd", "orb", "lsd-lbd-only")
STAGES = ("detect", "describe", "stereo", "match", "pose", "total")
TARGET = {"method": "orb+lsd-lbd", "fps": 15.0, "resolution": [640, 480]}


class BenchError(PlvoError):
    pass


class _Cached:
    """A stereo source whose frames are decoded once (timing excludes disk and PNG decoding)."""

    def __init__(self, seq, frames: int | None):
        n = len(seq) if frames is None else min(int(frames), len(seq))
        if n < 2:
            raise BenchError(f"{getattr(seq, 'path', 'sequence')}: need at least 2 frames to time VO, got {n}")
        self.rig = seq.rig
        self.timestamps = np.asarray(seq.timestamps[:n], np.float64)
        poses = getattr(seq, "poses_left", None)
        self.poses_left = None if poses is None else np.asarray(poses[:n], np.float64)
        self._frames = [seq.frame(i) for i in range(n)]

    def __len__(self) -> int:
        return len(self._frames)

    def frame(self, i: int):
        return self._frames[i]


class _Head(_Cached):
    """The first ``n`` frames of a cached source (warm-up pass)."""

    def __init__(self, src: _Cached, n: int):
        self.rig, self.timestamps, self._frames = src.rig, src.timestamps[:n], src._frames[:n]
        self.poses_left = None if src.poses_left is None else src.poses_left[:n]


def _load_avg() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def time_method(src, method: str, warmup: int = 3, config: dict | None = None) -> dict:
    """Run ``method`` over ``src`` (warm-up first) and summarise its speed."""
    if warmup > 1:
        run_vo(_Head(src, min(warmup, len(src))), method, progress=False, config=config)
    t0 = time.perf_counter()
    res = run_vo(src, method, progress=False, config=config)
    wall = time.perf_counter() - t0
    recs = res.records[1:]
    totals = np.array([r.timings.get("total", 0.0) for r in recs])
    stages = {}
    for k in STAGES:
        v = [r.timings[k] for r in recs if k in r.timings]
        stages[k] = round(1000.0 * float(np.median(v)), 3) if v else None
    gt = getattr(src, "poses_left", None)
    ate = None
    if gt is not None:  # a quick accuracy check beside the speed (no alignment, as 'run')
        e = np.linalg.norm(res.T_world_left[:, :3, 3] - np.asarray(gt)[: len(res.records), :3, 3], axis=1)
        ate = round(float(np.sqrt(np.mean(e**2))), 5)
    return {
        "method": method,
        "mode": res.mode,
        "frames": len(res.records),
        "fps": round(len(recs) / float(totals.sum()), 3) if totals.sum() > 0 else None,
        "fps_median_frame": round(1.0 / float(np.median(totals)), 3) if len(totals) else None,
        "median_stage_ms": stages,
        "run_wall_s": round(wall, 3),
        "tracked_pct": round(100.0 * float(np.mean([r.tracked for r in res.records])), 2),
        "n_lines_median": float(np.median([r.n_lines for r in res.records])),
        "n_points_median": float(np.median([r.n_points for r in res.records])),
        "ate_rmse_m": ate,
    }


def idle_estimate(src, method: str, serial: dict) -> dict | None:
    """Two-core estimate from serial measurements: the worker thread's share (left-image
    lines + point features, ``StereoVO.worker_job``) is timed alone here per frame; the
    main thread's is the rest of a serial frame. With the next frame's job prefetched, an
    otherwise idle 2-core machine needs about max(main, worker) per frame. An estimate,
    labelled so: where other processes already fill the cores the threads cannot overlap."""
    vo = StereoVO(src.rig, method, config={"tracking": {"threads": 1}})
    try:
        if not vo.use_lines or serial is None or not serial["median_stage_ms"]["total"]:
            return None
        work = []
        for i in range(len(src)):
            t0 = time.perf_counter()
            f = src.frame(i)
            vo.worker_job(np.asarray(f.left), np.asarray(f.right), None)
            work.append(time.perf_counter() - t0)
    finally:
        vo.close()  # restores torch's thread setting
    worker = 1000.0 * float(np.median(work[1:]))
    main = serial["median_stage_ms"]["total"] - worker
    wall = max(main, worker)
    return {
        "worker_ms": round(worker, 3),
        "main_ms": round(main, 3),
        "frame_ms": round(wall, 3),
        "fps": round(1000.0 / wall, 3) if wall > 0 else None,
        "note": "ESTIMATE for an idle 2-core machine from serial timings (not a measurement)",
    }


def _sequence_record(sequence, seq) -> dict:
    """Which sequence was timed, by what it is, never where it lay on this machine: its name
    (``scenario/condition``, a cache entry's label) and content fingerprint."""
    if not isinstance(sequence, (str, os.PathLike)):
        return {"sequence": type(sequence).__name__}
    return {
        "sequence": entry_label(sequence) or sequence_name(sequence, seq),
        "sequence_identity": sequence_identity(sequence),
    }


def bench_vo(
    sequence,
    methods: list[str] | None = None,
    frames: int | None = None,
    out_json: str | Path | None = None,
    warmup: int = 3,
) -> dict:
    """Time each VO method on ``sequence`` (a rendered sequence folder, or any stereo source:
    ``rig``, ``timestamps``, ``frame(i)``, ``len``) and write the JSON (see module doc)."""
    methods = list(methods or DEFAULT_METHODS)
    for m in methods:
        get_method(m)  # unknown names fail before any work, with the list of known ones
    seq = open_sequence(sequence) if isinstance(sequence, (str, os.PathLike)) else sequence
    src = _Cached(seq, frames)
    K = seq.rig.intrinsics
    load_before = _load_avg()
    per = {m: time_method(src, m, warmup) for m in methods}
    tgt = per.get(TARGET["method"])
    # the same method without the worker thread: what the two-thread layout buys on this
    # machine right now (nothing when other processes already fill both cores)
    serial = time_method(src, TARGET["method"], warmup, {"tracking": {"threads": 1}}) if tgt else None
    res_ok = [K.width, K.height] == TARGET["resolution"]
    result = {
        "benchmark": "vo",
        **_sequence_record(sequence, seq),
        "resolution": [K.width, K.height],
        "frames": len(src),
        "methods": per,
        "target": {
            **TARGET,
            "measured_fps": None if tgt is None else tgt["fps"],
            "ok": None if tgt is None or not res_ok else bool((tgt["fps"] or 0) >= TARGET["fps"]),
            "note": None if res_ok else f"sequence is {K.width}x{K.height}: the target is for 640x480",
        },
        "target_serial": serial,
        "target_idle_2core_estimate": idle_estimate(src, TARGET["method"], serial) if tgt else None,
        "stages_note": "median ms per frame (frame 0 excluded); detect/describe/stereo are work summed "
        "over the VO's two threads, total is wall-clock",
        "load_avg_before": load_before,
        "load_avg_after": _load_avg(),
        "machine": machine_info(),
        "date": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    write_result(Path(out_json) if out_json else RESULTS / "bench_vo.json", result)
    return result


def _table(r: dict) -> str:
    head = f"{'method':16s} {'FPS':>6s} " + " ".join(f"{s:>9s}" for s in STAGES)
    rows = [head]
    for m, v in r["methods"].items():
        st = v["median_stage_ms"]
        rows.append(
            f"{m:16s} {'-' if v['fps'] is None else format(v['fps'], '.2f'):>6s} "  # unmeasured: '-', never 0
            + " ".join(f"{'-' if st[s] is None else format(st[s], '.1f'):>9s}" for s in STAGES)
        )
    return "\n".join(rows)
