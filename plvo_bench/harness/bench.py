"""``plvo-bench bench WHAT``: argparse for the benchmarks of :mod:`plvo_bench.bench`."""

from __future__ import annotations

import argparse

from ..bench import noise as bench_noise
from ..bench.render import bench_render
from ..bench.vo import BenchError
from ..provenance import RESULTS
from ..suites.units import print_engine_bench
from . import bench_line_detect, bench_vo
from .suite import add_engine_choice


def _cmd_bench(args: argparse.Namespace) -> int:
    if args.what == "line-detect":
        return bench_line_detect.run_cli(args)
    if getattr(args, "paths", None):
        raise BenchError(f"bench {args.what}: unexpected arguments {' '.join(args.paths)}")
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
