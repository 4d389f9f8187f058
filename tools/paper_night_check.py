"""The reference paper's night, measured: does ``night_unlit`` reproduce its direction (fewer
point detections, a larger ATE than clear) on a rendered drive? Not collected by pytest.

    python tools/paper_night_check.py ROOT RUNS --out results/paper_night_check_default.json

ROOT holds the rendered conditions (``ROOT/clear``, ``ROOT/night_unlit``, ...); RUNS holds run
folders named ``<condition>-<mode>`` (``plvo-bench run orb+lsd-lbd ROOT/<c> --mode <m> --out
RUNS/<c>-<m>``). Detections are counted at a FIXED ORB threshold (FAST 20, no top-k cap: a capped
detector returns 1000 in every condition and cannot show the loss), at XFeat's fixed heatmap
threshold (0.05, NMS 5, no cap: the learned-detector analogue of the paper's SuperPoint count)
and as the share of the clear
frame's keypoints found again within 2 px at the same frame (the GT poses of every condition are
the same).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

from plvo_bench.dataset.reader import Sequence
from plvo_bench.provenance import write_result

FAST_THRESHOLD = 20
REPEAT_PX = 2.0
# The learned-detector analogue of the paper's SuperPoint count (SuperPoint keeps heatmap
# peaks above a fixed threshold after NMS): XFeat at its own default threshold, no top-k cap.
XFEAT_THRESHOLD = 0.05


def _xfeat_counter():
    """``image -> number of XFeat keypoints`` at the fixed threshold (None: XFeat not installed)."""
    try:
        from plvo_bench.learned.xfeat_features import XFeatDense
    except ImportError:
        return None
    det = XFeatDense(top_k=65_536, detection_threshold=XFEAT_THRESHOLD)
    return lambda img: float(len(det.detect(img).keypoints))


def _keypoints(img: np.ndarray) -> np.ndarray:
    orb = cv2.ORB_create(nfeatures=1_000_000, fastThreshold=FAST_THRESHOLD)
    return np.array([k.pt for k in orb.detect(img, None)], np.float64).reshape(-1, 2)


def _found_again(ref: np.ndarray, other: np.ndarray) -> float:
    if len(ref) == 0:
        return float("nan")
    if len(other) == 0:
        return 0.0
    d = np.linalg.norm(ref[:, None, :] - other[None, :, :], axis=2).min(axis=1)
    return float(np.mean(d <= REPEAT_PX))


def _ci(x: list[float], seed: int = 0) -> list[float]:
    a = np.asarray(x, float)
    rng = np.random.default_rng(seed)
    means = a[rng.integers(0, len(a), (2000, len(a)))].mean(axis=1)
    return [float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("root", type=Path)
    ap.add_argument("runs", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    conds = sorted(p.name for p in a.root.iterdir() if (p / "manifest.json").is_file())
    seqs = {c: Sequence.open(a.root / c) for c in conds}
    n = min(len(s) for s in seqs.values())
    clear_kp = [_keypoints(seqs["clear"].frame(i).left) for i in range(n)]
    detections, repeat, xfeat = {}, {}, {}
    count_xfeat = _xfeat_counter()
    for c in conds:
        if count_xfeat is not None:
            xs = [count_xfeat(seqs[c].frame(i).left) for i in range(n)]
            xfeat[c] = {"mean": float(np.mean(xs)), "ci95": _ci(xs), "per_frame": xs}
        kps = clear_kp if c == "clear" else [_keypoints(seqs[c].frame(i).left) for i in range(n)]
        counts = [float(len(k)) for k in kps]
        again = [_found_again(clear_kp[i], kps[i]) for i in range(n)]
        detections[c] = {"mean": float(np.mean(counts)), "ci95": _ci(counts), "per_frame": counts}
        repeat[c] = {"mean": float(np.nanmean(again)), "ci95": _ci([v for v in again if v == v])}
    runs = {}
    for d in sorted(p for p in a.runs.iterdir() if (p / "metrics.json").is_file()):
        m = json.loads((d / "metrics.json").read_text())
        t = m["trajectory"]
        runs[d.name] = {
            "method": m["method"],
            "mode": m["mode"],
            "condition": m["condition"],
            "ate_rmse_m": t["ate"]["rmse"],
            "seg_trans_pct": (t.get("segments") or {}).get("trans_pct"),
            "tracked_pct": m["tracking"]["frames_tracked_pct"],
            "point_matches": m["matching"]["points"]["matches"],
        }
    ratios = {
        mode: runs[f"night_unlit-{mode}"]["ate_rmse_m"] / runs[f"clear-{mode}"]["ate_rmse_m"]
        for mode in ("points", "both")
        if f"night_unlit-{mode}" in runs and f"clear-{mode}" in runs
    }
    result = {
        "command": " ".join(["python", "tools/paper_night_check.py", *(argv or sys.argv[1:])]),
        "frames": n,
        "fast_threshold": FAST_THRESHOLD,
        "repeat_px": REPEAT_PX,
        "orb_detections_fixed_threshold": detections,
        "xfeat_threshold": XFEAT_THRESHOLD,
        "xfeat_detections_fixed_threshold": xfeat,
        "clear_keypoints_found_again": repeat,
        "runs": runs,
        "ate_ratio_night_unlit_over_clear": ratios,
        "manifest_lux_median": {
            c: json.loads((a.root / c / "manifest.json").read_text()).get("road_illuminance", {}).get("median_lux")
            for c in conds
        },
    }
    write_result(a.out, result)
    print(json.dumps({k: result[k] for k in ("ate_ratio_night_unlit_over_clear", "manifest_lux_median")}))
    print({c: round(v["mean"]) for c, v in detections.items()}, {c: round(v["mean"], 3) for c, v in repeat.items()})
    return 0


if __name__ == "__main__":
    sys.exit(main())
