"""Matcher benchmark: time per pair of our P-point GNN vs the pretrained LighterGlue at
512 / 1024 / 2048 keypoints, same run, same pair, CPU; plus the line matchers.

``plvo-bench bench matcher [--sequence out/default/clear] [--json results/bench_matcher.json]``
Without a sequence a synthetic textured homography pair is used.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from ..dataset.reader import Sequence
from ..provenance import RESULTS, machine_info, write_result
from .lighterglue import lighterglue
from .line_gnn import line_gnn
from .pairs import lsd_lines
from .point_gnn import point_gnn
from .sold2_matcher import sold2_matcher
from .synthetic import homography_pair
from .xfeat_features import xfeat

KEYPOINT_COUNTS = (512, 1024, 2048)


def _median_time(fn, runs: int) -> float:
    fn()  # warm-up: allocations, kernel selection
    ts = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def _pair(sequence: str | None) -> tuple[np.ndarray, np.ndarray, str]:
    if sequence:
        seq = Sequence.open(sequence)
        i = min(len(seq) - 1, len(seq) // 2)
        return seq.image("left", i - 1), seq.image("left", i), f"{sequence} frames {i - 1},{i}"
    a, b, _ = homography_pair(np.random.default_rng(0), 640, 480, strength=0.05)
    return a, b, "synthetic homography pair 640x480"


def bench_matchers(
    sequence: str | None = None, *, runs: int = 5, threads: tuple[int, ...] = (1, 2), out_json: str | Path | None = None
) -> dict:
    img0, img1, source = _pair(sequence)
    rows = []
    lg, pg = lighterglue(), point_gnn()
    for n in KEYPOINT_COUNTS:
        det = xfeat(top_k=n, detection_threshold=0.0)  # threshold 0: reach the requested count
        f0, f1 = det.detect(img0), det.detect(img1)
        for t in threads:
            torch.set_num_threads(t)
            with torch.inference_mode():
                rows.append(
                    {
                        "keypoints": [len(f0.keypoints), len(f1.keypoints)],
                        "threads": t,
                        "xfeat_detect_describe_s": _median_time(lambda det=det: det.detect(img0), runs),
                        "point_gnn_s": _median_time(lambda f0=f0, f1=f1: pg.match_features(f0, f1), runs),
                        "lighterglue_s": _median_time(lambda f0=f0, f1=f1: lg.match_features(f0, f1), runs),
                    }
                )
    det = xfeat()
    f0, f1 = det.detect(img0), det.detect(img1)
    l0, l1 = lsd_lines(img0, 15), lsd_lines(img1, 15)
    ln, sm = line_gnn(), sold2_matcher()
    torch.set_num_threads(1)
    with torch.inference_mode():
        lines = {
            "lines": [len(l0), len(l1)],
            "lpoints": [len(ln.lpoints(l0, f0)), len(ln.lpoints(l1, f1))],
            "lpoint_gnn_vote_s": _median_time(lambda: ln.match_lines(l0, f0, l1, f1), runs),
            "sold2_nw_s": _median_time(lambda: sm.match(l0, f0, l1, f1), runs),
        }
    result = {
        "benchmark": "matcher",
        "pair": source,
        "runs": runs,
        "point_gnn_config": {k: pg.conf[k] for k in ("descriptor_dim", "layers", "heads", "sinkhorn_iters")},
        "points": rows,
        "lines": lines,
        "machine": machine_info(),
        "date": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    write_result(Path(out_json) if out_json else RESULTS / "bench_matcher.json", result)
    return result


def table(r: dict) -> str:
    """The result of :func:`bench_matchers` as text, one line per keypoint count and thread
    setting, then the line matchers (the CLI prints it)."""
    rows = [
        f"{row['keypoints'][0]:>5} kpts, {row['threads']} thread(s): point-gnn {row['point_gnn_s'] * 1e3:7.1f} ms"
        f"  lighterglue {row['lighterglue_s'] * 1e3:7.1f} ms  (xfeat {row['xfeat_detect_describe_s'] * 1e3:.0f} ms)"
        for row in r["points"]
    ]
    ln = r["lines"]
    rows.append(
        f"lines {ln['lines']}: lpoint-gnn+vote {ln['lpoint_gnn_vote_s'] * 1e3:.1f} ms, "
        f"sold2-nw {ln['sold2_nw_s'] * 1e3:.1f} ms"
    )
    return "\n".join(rows)
