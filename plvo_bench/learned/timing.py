"""Wall-clock timings of the learned components on one 640 x 480 pair (median of runs).

``python -m plvo_bench.learned.timing [--image a.png --image2 b.png] [--threads 2]``
Without images a synthetic textured homography pair is used (timings depend on the
number of keypoints / lines, which the output reports).
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch


def _median_time(fn, runs: int) -> float:
    fn()  # warm-up (allocations, kernel selection)
    ts = []
    for _ in range(runs):
        t0 = time.perf_counter(); fn(); ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def measure(img0: np.ndarray, img1: np.ndarray, runs: int = 5, top_k: int = 1024) -> dict:
    from .lighterglue import lighterglue
    from .line_gnn import line_gnn
    from .pairs import lsd_lines
    from .point_gnn import point_gnn
    from .sold2_matcher import sold2_matcher
    from .xfeat_features import xfeat

    det = xfeat(top_k=top_k)
    f0, f1 = det.detect(img0), det.detect(img1)
    l0, l1 = lsd_lines(img0, 15), lsd_lines(img1, 15)
    lg, pg, ln, sm = lighterglue(), point_gnn(), line_gnn(), sold2_matcher()
    q0, q1 = ln.lpoints(l0, f0), ln.lpoints(l1, f1)
    return {
        "image": list(img0.shape[::-1]), "threads": torch.get_num_threads(),
        "n_keypoints": [len(f0.keypoints), len(f1.keypoints)], "n_lines": [len(l0), len(l1)],
        "n_lpoints": [len(q0), len(q1)],
        "xfeat_detect_describe_s": _median_time(lambda: det.detect(img0), runs),
        "lighterglue_match_s": _median_time(lambda: lg.match_features(f0, f1), runs),
        "point_gnn_match_s": _median_time(lambda: pg.match_features(f0, f1), runs),
        "point_gnn_config": {k: pg.conf[k] for k in ("descriptor_dim", "layers", "heads", "sinkhorn_iters")},
        "lpoints_sample_s": _median_time(lambda: ln.lpoints(l0, f0), runs),
        "line_gnn_match_s": _median_time(lambda: ln.match_lines(l0, f0, l1, f1), runs),
        "sold2_nw_match_s": _median_time(lambda: sm.match(l0, f0, l1, f1), runs),
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--image"); ap.add_argument("--image2")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--top-k", type=int, default=1024)
    a = ap.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    if a.image:
        import cv2
        img0 = cv2.imread(a.image, cv2.IMREAD_GRAYSCALE)
        img1 = cv2.imread(a.image2 or a.image, cv2.IMREAD_GRAYSCALE)
    else:
        from .synthetic import homography_pair
        img0, img1, _ = homography_pair(np.random.default_rng(0), 640, 480, strength=0.05)
    print(json.dumps(measure(img0, img1, a.runs, a.top_k), indent=1))


if __name__ == "__main__":
    main()
