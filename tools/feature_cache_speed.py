"""Wall time of a VO run without the feature cache, with it cold, and warm (the same run, and a
RANSAC-seed null rerun), on one rendered sequence; checks the trajectories' bytes agree.

    python tools/feature_cache_speed.py SEQUENCE_DIR [--method orb+lsd-lbd] [--mode both]
        [--frames N] [--repeats 3] [--json OUT.json]

Each timing is the median of ``--repeats`` runs of ``run_vo`` (frames read from disk included;
the cold runs each start from an empty cache folder).
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from pathlib import Path

from plvo_bench.dataset.reader import open_sequence
from plvo_bench.provenance import machine_info, write_result
from plvo_bench.vo import run_vo


class _First:
    """The first ``n`` frames of a sequence (same rig, manifest and frames)."""

    def __init__(self, seq, n: int):
        self.seq, self.n = seq, min(n, len(seq))
        self.rig, self.timestamps, self.manifest = seq.rig, seq.timestamps[: self.n], seq.manifest

    def __len__(self) -> int:
        return self.n

    def frame(self, i: int):
        return self.seq.frame(i)


def _timed(source, method: str, mode: str, config: dict):
    t0 = time.perf_counter()
    r = run_vo(source, method, mode, config=config, progress=False)
    return time.perf_counter() - t0, r


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sequence")
    ap.add_argument("--method", default="orb+lsd-lbd")
    ap.add_argument("--mode", default="both")
    ap.add_argument("--frames", type=int, default=0, help="first N frames only (0 = all)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    seq = open_sequence(a.sequence)
    source = _First(seq, a.frames) if a.frames else seq
    walls: dict[str, list[float]] = {"uncached": [], "cold": [], "warm": [], "warm_ransac_seed_1": []}
    same = True
    with tempfile.TemporaryDirectory(prefix="plvo-feature-cache-") as tmp:
        cache = Path(tmp) / "features"
        for _ in range(a.repeats):
            w, plain = _timed(source, a.method, a.mode, {})
            walls["uncached"].append(w)
            shutil.rmtree(cache, ignore_errors=True)
            w, cold = _timed(source, a.method, a.mode, {"tracking": {"feature_cache": str(cache)}})
            walls["cold"].append(w)
            w, warm = _timed(source, a.method, a.mode, {"tracking": {"feature_cache": str(cache)}})
            walls["warm"].append(w)
            seeded = {"tracking": {"feature_cache": str(cache)}, "pose": {"ransac_seed": 1}}
            w, _ = _timed(source, a.method, a.mode, seeded)
            walls["warm_ransac_seed_1"].append(w)
            same &= plain.T_world_left.tobytes() == cold.T_world_left.tobytes() == warm.T_world_left.tobytes()
    med = {k: statistics.median(v) for k, v in walls.items()}
    n = len(source)
    result = {
        "benchmark": "feature_cache",
        "sequence": Path(a.sequence).name,
        "method": a.method,
        "mode": a.mode,
        "frames": n,
        "wall_s_median": med,
        "wall_s_all": walls,
        "ms_per_frame": {k: 1000 * v / n for k, v in med.items()},
        "speedup_warm_vs_uncached": med["uncached"] / med["warm"],
        "speedup_warm_seed_vs_uncached": med["uncached"] / med["warm_ransac_seed_1"],
        "cold_overhead_pct": 100 * (med["cold"] / med["uncached"] - 1),
        "identical_trajectories": same,
        "machine": machine_info(),
    }
    for k, v in result["ms_per_frame"].items():
        print(f"{k:>20}: {v:7.1f} ms/frame")
    print(f"warm vs uncached {result['speedup_warm_vs_uncached']:.2f}x; same bytes: {same}")
    if a.json:
        write_result(Path(a.json), result)
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
