"""Benchmarks that write JSON into results/ (speed targets are checked here, not in tests).

``plvo-bench bench render``: stereo pairs/s with ground truth per condition and the
pipeline overhead ratio = pipeline wall time / (sum of raw ``mi.render`` times for the
same frames, colour + ground-truth passes, + the OIDN denoising of the colour frames).
Target <= 1.2.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from ..atomic import write_json
from ..provenance import RESULTS, machine_info
from ..render.variant import select_variant
from ..scenario import load_scenario
from . import bench_line_detect, bench_noise, bench_vo
from .render_job import render_scenario
from .suite import add_engine_choice, print_engine_bench


def bench_render(
    scenario: str | Path = "scenarios/default.toml",
    *,
    frames: int = 6,
    conditions: list[str] | None = None,
    quality: str = "full",
    out_json: str | Path | None = None,
    keep: str | Path | None = None,
) -> dict:
    """Render the first ``frames`` frames of each condition into a fresh folder and time it.

    The first frame of each condition includes scene JIT warm-up; it is reported
    separately and excluded from the steady-state numbers.
    """
    sc = load_scenario(scenario)
    work = Path(keep) if keep else Path(tempfile.mkdtemp(prefix="plvo-bench-render-"))
    try:
        t0 = time.perf_counter()
        stats = render_scenario(
            scenario,
            work,
            conditions=conditions,
            frames=frames,
            quality=quality,
            progress=True,
            cache_dir=work / ".cache",
        )
        total = time.perf_counter() - t0
    finally:
        if not keep:
            shutil.rmtree(work, ignore_errors=True)
    per_cond = {}
    for name, st in stats.items():
        steady = st.frame_seconds[1:] or st.frame_seconds
        per_cond[name] = {
            "frames": st.frames_rendered,
            "first_frame_s": round(st.frame_seconds[0], 4) if st.frame_seconds else None,
            "steady_frame_s": round(sum(steady) / len(steady), 4) if steady else None,
            "stereo_pairs_per_s": round(len(steady) / sum(steady), 4) if steady else None,
            "scene_load_s": round(st.load_seconds, 3),
            "raw_render_s": round(st.render_seconds, 3),
            "raw_gt_render_s": round(st.gt_render_seconds, 3),
            "denoise_s": round(st.denoise_seconds, 3),
            "pipeline_wall_s": round(st.wall_seconds, 3),
            "overhead_ratio": round(st.overhead_ratio, 4) if st.overhead_ratio else None,
        }
    result = {
        "benchmark": "render",
        "scenario": str(scenario),
        "resolution": [sc.camera.width, sc.camera.height],
        "spp": sc.render.preview_spp if quality == "preview" else sc.render.spp,
        "quality": quality,
        "frames_per_condition": frames,
        "variant": select_variant(sc.render.variant).to_dict(),
        "conditions": per_cond,
        "overhead_target": 1.2,
        "overhead_ok": all((c["overhead_ratio"] or 99) <= 1.2 for c in per_cond.values()),
        "total_wall_s": round(total, 2),
        "machine": machine_info(),
        "date": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    out_json = Path(out_json) if out_json else RESULTS / "bench_render.json"
    write_json(out_json, result)
    return result


def _cmd_bench(args: argparse.Namespace) -> int:
    if args.what == "line-detect":
        return bench_line_detect.run_cli(args)
    if getattr(args, "paths", None):
        raise bench_vo.BenchError(f"bench {args.what}: unexpected arguments {' '.join(args.paths)}")
    if args.what == "render":
        r = bench_render(
            args.scenario or "scenarios/default.toml",
            frames=args.frames or 6,
            conditions=args.conditions,
            quality=args.quality,
            out_json=args.json,
        )
        for name, c in r["conditions"].items():
            print(
                f"{name:>8}: {c['stereo_pairs_per_s']} stereo pairs/s with GT, overhead ratio "
                f"{c['overhead_ratio']} (first frame {c['first_frame_s']} s)"
            )
        print(f"written {args.json or RESULTS / 'bench_render.json'}")
        return 0
    if args.what == "engine":  # the same as `plvo-bench suite bench-engine SUITE`
        return print_engine_bench(args.suite or "suites/tiny.toml", args.json, args.engines)
    if args.what == "fog-sweep":
        out = args.json or RESULTS / "bench_fog_sweep.json"
        bench_noise.print_sweep(bench_noise.bench_fog_sweep(args.scenario or "scenarios/fog_sweep.toml", out))
        print(f"written {out}")
        return 0
    if args.what == "noise":
        r = bench_noise.bench_noise(
            args.scenario or "scenarios/default.toml",
            frame=16 if args.frames is None else args.frames,
            ref_spp=args.ref_spp,
            conditions=args.conditions,
            sweep=None if args.no_sweep else args.sweep,
            out_json=args.json,
        )
        bench_noise.print_summary(r)
        print(f"written {args.json or RESULTS / 'bench_noise.json'} and its .png")
        return 0
    return bench_vo.run_cli(args)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bench",
        help="benchmarks writing JSON to results/: render | noise | fog-sweep | engine | vo | matcher | line-detect",
    )
    p.add_argument("what", choices=("render", "noise", "fog-sweep", "engine", "vo", "matcher", "line-detect"))
    p.add_argument(
        "--suite", help="engine bench: suite TOML (default suites/tiny.toml); line-detect: score its cached sequences"
    )
    p.add_argument("--scenario", help="scenario TOML (render bench; default scenarios/default.toml)")
    p.add_argument("--sequence", help="rendered sequence folder (vo bench)")
    p.add_argument("--methods", nargs="+", help="methods to time (vo bench)")
    p.add_argument("--frames", type=int, help="frames per condition / sequence (noise bench: the frame index)")
    p.add_argument("--ref-spp", type=int, default=256, help="noise bench: spp of each of the two references")
    p.add_argument("--sweep", default="scenarios/fog_sweep.toml", help="noise bench: fog sweep scenario")
    p.add_argument("--no-sweep", action="store_true", help="noise bench: skip the fog sweep")
    p.add_argument("--conditions", nargs="+", metavar="NAME")
    p.add_argument("--quality", choices=("preview", "full"), default="full")
    p.add_argument("--json", help="output JSON path (default results/bench_<what>.json)")
    add_engine_choice(p)
    bench_line_detect.add_arguments(p)
    p.set_defaults(func=_cmd_bench)
