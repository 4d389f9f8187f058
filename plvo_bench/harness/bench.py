"""``plvo-bench bench BENCHMARK``: argparse for the benchmarks of :mod:`plvo_bench.bench`.

One subcommand per benchmark, each with only its own options, so ``bench render --help``
says what the render benchmark takes."""

from __future__ import annotations

import argparse

from ..bench import noise as bench_noise
from ..bench import sweeps as bench_sweeps
from ..bench.render import bench_render
from ..paths import project_file
from ..provenance import RESULTS
from ..suites.units import print_engine_bench
from . import bench_line_detect, bench_vo
from .suite import add_engine_choice


def _render(a: argparse.Namespace) -> int:
    r = bench_render(a.scenario, frames=a.frames, conditions=a.conditions, quality=a.quality, out_json=a.json)
    for name, c in r["conditions"].items():
        print(
            f"{name:>8}: {c['stereo_pairs_per_s']} stereo pairs/s with GT, overhead ratio "
            f"{c['overhead_ratio']} (first frame {c['first_frame_s']} s)"
        )
    print(f"written {a.json or RESULTS / 'bench_render.json'}")
    return 0


def _noise(a: argparse.Namespace) -> int:
    r = bench_noise.bench_noise(
        a.scenario,
        frame=a.frame,
        ref_spp=a.ref_spp,
        conditions=a.conditions,
        sweep=None if a.no_sweep else a.sweep,
        out_json=a.json,
    )
    bench_noise.print_summary(r)
    print(f"written {a.json or RESULTS / 'bench_noise.json'} and its .png")
    return 0


def _fog_sweep(a: argparse.Namespace) -> int:
    out = a.json or RESULTS / "bench_fog_sweep.json"
    bench_noise.print_sweep(bench_noise.bench_fog_sweep(a.scenario, out))
    print(f"written {out}")
    return 0


def _sweep(a: argparse.Namespace) -> int:
    r = bench_sweeps.bench_sweep(
        a.knob, a.scenario, drives=a.drives, frames=a.frames, vo=not a.no_vo, out_json=a.json, png=a.png
    )
    bench_sweeps.print_sweep(r)
    print(f"written {a.json or RESULTS / f'bench_sweep_{a.knob}.json'}")
    return 0


def _json(p: argparse.ArgumentParser, name: str) -> None:
    p.add_argument("--json", help=f"output JSON path (default: results/{name}.json)")


def _conditions(p: argparse.ArgumentParser) -> None:
    p.add_argument("--conditions", nargs="+", metavar="NAME", help="only these conditions (default: all)")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmarks writing JSON to results/ (speed and noise targets are checked here)")
    b = p.add_subparsers(dest="what", metavar="BENCHMARK", required=True)

    r = b.add_parser("render", help="stereo pairs/s with GT per condition and the pipeline overhead ratio")
    r.add_argument(
        "--scenario", type=project_file, default="scenarios/default.toml", help="scenario TOML (default: %(default)s)"
    )
    r.add_argument("--frames", type=int, default=6, help="frames per condition (default: %(default)s)")
    r.add_argument("--quality", choices=("preview", "full"), default="full", help="render quality (default: full)")
    _conditions(r)
    _json(r, "bench_render")
    r.set_defaults(func=_render)

    n = b.add_parser("noise", help="render noise vs sensor noise per condition against a converged reference")
    n.add_argument(
        "--scenario", type=project_file, default="scenarios/default.toml", help="scenario TOML (default: %(default)s)"
    )
    n.add_argument("--frame", "--frames", type=int, default=16, help="frame index measured (default: %(default)s)")
    n.add_argument("--ref-spp", type=int, default=256, help="spp of each of the two references (default: 256)")
    n.add_argument(
        "--sweep",
        type=project_file,
        default="scenarios/fog_sweep.toml",
        help="fog sweep scenario (default: %(default)s)",
    )
    n.add_argument("--no-sweep", action="store_true", help="skip the fog sweep")
    _conditions(n)
    _json(n, "bench_noise")
    n.set_defaults(func=_noise)

    f = b.add_parser("fog-sweep", help="ORB / LSD counts and repeatability as the fog thickens")
    f.add_argument(
        "--scenario",
        type=project_file,
        default="scenarios/fog_sweep.toml",
        help="sweep scenario (default: %(default)s)",
    )
    _json(f, "bench_fog_sweep")
    f.set_defaults(func=_fog_sweep)

    w = b.add_parser("sweep", help="one physical knob swept: fixed-threshold ORB / LSD counts, VO robustness curve")
    w.add_argument("knob", choices=sorted(bench_sweeps.KNOBS), help="the knob swept")
    w.add_argument("--scenario", type=project_file, help="sweep scenario (default: the knob's scenarios/sweep_*.toml)")
    w.add_argument("--drives", type=int, default=1, help="drives (seed, seed + 1, ...) (default: %(default)s)")
    w.add_argument("--frames", type=int, help="frames per drive (default: the scenario's)")
    w.add_argument("--no-vo", action="store_true", help="features only, no robustness curve")
    w.add_argument("--png", help="robustness curve PNG (default: results/robustness_KNOB.png)")
    _json(w, "bench_sweep_KNOB")
    w.set_defaults(func=_sweep)

    e = b.add_parser("engine", help="suite render throughput per engine (the same as `suite bench-engine`)")
    e.add_argument("--suite", type=project_file, default="suites/tiny.toml", help="suite TOML (default: %(default)s)")
    add_engine_choice(e)
    _json(e, "bench_engine")
    e.set_defaults(func=lambda a: print_engine_bench(a.suite, a.json, a.engines))

    for what, helptext in (("vo", "VO frames/s per method, per stage"), ("matcher", "learned matcher time per pair")):
        v = b.add_parser(what, help=helptext)
        v.add_argument("--sequence", help="rendered sequence folder (required for vo), e.g. out/default/clear")
        if what == "vo":
            v.add_argument("--methods", nargs="+", metavar="METHOD", help="methods to time (default: the classical)")
            v.add_argument("--frames", type=int, help="only the first N frames (default: all)")
        _json(v, f"bench_{what}")
        v.set_defaults(func=bench_vo.run_cli)

    d = b.add_parser("line-detect", help="line detectors against the exact 2D GT, per condition")
    d.add_argument("--suite", type=project_file, help="score the suite's cached sequences")
    _conditions(d)
    _json(d, "bench_line_detect")
    bench_line_detect.add_arguments(d)
    d.set_defaults(func=bench_line_detect.run_cli)
