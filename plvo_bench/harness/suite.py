"""``plvo-bench suite render|run|list|bench-engine``: argparse for :mod:`plvo_bench.suites.units`."""

from __future__ import annotations

import argparse

from ..harness.config_args import add_config_args, config_from_args
from ..paths import project_file
from ..suites.cache import DEFAULT_CACHE
from ..suites.engines import ENGINES, EngineConfig
from ..suites.units import BENCH_ENGINES, DEFAULT_BENCH_ENGINES, list_suite, print_engine_bench, render_suite, run_suite


def _engine_config(args: argparse.Namespace) -> EngineConfig:
    return EngineConfig(
        engine=args.engine,
        workers=args.workers,
        address=args.address,
        retries=args.retries,
        gpus_per_unit=getattr(args, "gpus", 0.0),
        threads=args.threads,
    )


def _cmd_render(args: argparse.Namespace) -> int:
    s = render_suite(args.suite, args.cache, _engine_config(args), chunk=args.chunk, variant=args.variant)
    print(
        f"suite {s['suite']}: {s['entries']} sequences in {s['cache']}, rendered {s['frames_rendered']} of "
        f"{s['frames_total']} frames in {s['units']} units ({s['engine']} engine, {s['wall_s']:.1f} s)"
    )
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    rep = run_suite(
        args.suite,
        args.cache,
        args.out,
        _engine_config(args),
        methods=args.methods,
        compare=tuple(args.compare) if args.compare else None,
        variant=args.variant,
        force=args.force,
        config=config_from_args(args),
    )
    print(rep["markdown_path"])
    return 3 if rep["failed"] else 0


def _cmd_list(args: argparse.Namespace) -> int:
    for r in list_suite(args.suite, args.cache, args.variant):
        print(f"{r['sequence']:>20}/{r['condition']:<10} {r['split']:<5} {r['key'][:12]} {r['state']:<16} {r['dir']}")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    return print_engine_bench(args.suite, args.json, args.engines)


def add_engine_choice(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--engines",
        nargs="+",
        choices=list(BENCH_ENGINES),
        metavar="ENGINE",
        help=f"engines to time besides the serial loop (default: {' '.join(DEFAULT_BENCH_ENGINES)})",
    )


def _common(p: argparse.ArgumentParser, engine: bool = True) -> None:
    p.add_argument(
        "suite",
        type=project_file,
        help="suite TOML file, e.g. suites/tiny.toml (a relative path absent here: the project's)",
    )
    p.add_argument(
        "--cache",
        default=str(DEFAULT_CACHE),
        help="dataset cache root (default: %(default)s, cache/ of the project root)",
    )
    p.add_argument("--variant", help="Mitsuba variant of the cached renders (default: what this machine uses)")
    if engine:
        p.add_argument(
            "--engine",
            choices=ENGINES,
            default="local",
            help="local: spawned worker processes (default); ray: Ray tasks",
        )
        p.add_argument("--workers", type=int, help="local workers / local Ray CPUs (default: one per core)")
        p.add_argument("--address", help="ray: address of an existing cluster (default: start a local instance)")
        p.add_argument("--retries", type=int, default=2, help="runs of a unit again after its worker died")
        p.add_argument("--threads", type=int, help="drjit threads per render unit (default: cores / workers; ray: 1)")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("suite", help="benchmark suites: render into the dataset cache, run, list")
    ss = p.add_subparsers(dest="suite_command", metavar="SUITE_COMMAND", required=True)
    r = ss.add_parser("render", help="render what the cache lacks (resumable)")
    _common(r)
    r.add_argument("--chunk", type=int, help="frames per work unit (default: the suite's chunk_frames)")
    r.add_argument("--gpus", type=float, default=0.0, help="ray: GPUs per task (1: one render per GPU)")
    r.set_defaults(func=_cmd_render)
    u = ss.add_parser("run", help="run the suite's methods on the cached sequences, write the CI report")
    _common(u)
    u.add_argument("--out", help="runs and report folder (default: out/suites/<suite name>)")
    u.add_argument("--methods", nargs="+", metavar="METHOD", help="instead of the suite's methods")
    u.add_argument(
        "--compare",
        nargs=2,
        metavar=("A", "B"),
        help="paired comparison of two 'method/mode' labels, e.g. orb+lsd-lbd/both method2/both",
    )
    u.add_argument("--force", action="store_true", help="redo finished runs")
    add_config_args(u)
    u.set_defaults(func=_cmd_run)
    ls = ss.add_parser("list", help="what the cache holds for a suite")
    _common(ls, engine=False)
    ls.set_defaults(func=_cmd_list)
    b = ss.add_parser("bench-engine", help="serial vs local-1 / local-2 / ray-2 render timing -> JSON")
    b.add_argument(
        "suite",
        nargs="?",
        type=project_file,
        default="suites/tiny.toml",
        help="suite TOML to time (default: %(default)s)",
    )
    b.add_argument("--json", help="output (default results/bench_engine.json)")
    add_engine_choice(b)
    b.set_defaults(func=_cmd_bench)
