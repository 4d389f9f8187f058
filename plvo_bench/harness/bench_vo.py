"""``plvo-bench bench vo|matcher``: argparse for :mod:`plvo_bench.bench.vo`."""

from __future__ import annotations

import argparse
import importlib.util

from ..bench.vo import BenchError, _table, bench_vo
from ..provenance import RESULTS


def run_cli(args: argparse.Namespace) -> int:
    """Entry of ``plvo-bench bench vo|matcher`` (args: .what, .sequence, .methods, .frames, .json)."""
    what = getattr(args, "what", "vo")
    if what == "matcher":
        if importlib.util.find_spec("plvo_bench.learned.bench") is None:
            raise BenchError(
                "bench matcher: the learned matcher benchmark lives in plvo_bench.learned.bench, "
                "which is not installed in this checkout"
            )
        # here, not at the top: it imports torch (the learned networks), `bench vo` does not
        from ..learned import bench as learned_bench  # type: ignore[attr-defined]

        print(learned_bench.table(learned_bench.bench_matchers(args.sequence, out_json=args.json)))
        return 0
    if what != "vo":
        raise BenchError(f"bench: expected 'vo' or 'matcher' here, got {what!r}")
    if not getattr(args, "sequence", None):
        raise BenchError(
            "bench vo: --sequence is required (a rendered 640x480 sequence folder, e.g. out/vo_dev/default/clear)"
        )
    out = getattr(args, "json", None) or RESULTS / "bench_vo.json"
    r = bench_vo(args.sequence, getattr(args, "methods", None), getattr(args, "frames", None), out)
    print(_table(r))
    t = r["target"]
    print(
        f"target {t['method']} >= {t['fps']} FPS: measured {t['measured_fps']} -> "
        f"{'ok' if t['ok'] else 'NOT met' if t['ok'] is False else 'n/a'} (load {r['load_avg_before']})"
    )
    if r.get("target_serial"):
        print(f"  serial (threads=1): {r['target_serial']['fps']} FPS")
    est = r.get("target_idle_2core_estimate")
    if est:
        print(f"  idle 2-core estimate: {est['fps']} FPS (main {est['main_ms']} ms, worker {est['worker_ms']} ms)")
    print(f"written {out}")
    return 0
