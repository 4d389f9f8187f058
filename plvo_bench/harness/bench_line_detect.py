"""``plvo-bench bench line-detect``: argparse for :mod:`plvo_bench.bench.line_detect`."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..bench.line_detect import DEFAULT_JSON, REFERENCE, bench_line_detect, table_rows
from ..bench.vo import BenchError
from ..harness.suite_cache import sources
from ..settings import toml_string
from ..suites.cache import DEFAULT_CACHE


def run_cli(args: argparse.Namespace) -> int:
    """Entry of ``plvo-bench bench line-detect``."""
    if args.stride < 1:
        raise BenchError(f"--stride: expected an integer >= 1, got {args.stride}")
    sets = list(args.sets or [])
    if args.weights:
        sets.append(f"sold2-lite:weights={toml_string(args.weights)}")
    dets = args.detectors or ([REFERENCE, "sold2-lite"] if args.weights else [REFERENCE])
    r = bench_line_detect(
        sources(args, args.paths),
        dets,
        sets=sets,
        stride=args.stride,
        cameras=tuple(args.cameras),
        conditions=args.conditions,
        out_json=args.json,
        allow_seen_worlds=args.allow_seen_worlds,
        progress=not args.no_progress,
    )
    print("\n".join(table_rows(r)))
    for name, c in r["comparison"].items():
        print(f"{name} {'beats' if c['beats_reference'] else 'does not beat'} {c['reference']} (segment F1)")
    out = Path(args.json) if args.json else DEFAULT_JSON
    print(f"written {out} (+ {out.with_suffix('.md').name}, {out.with_suffix('.png').name})")
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The line-detect options of the ``bench`` parser (``--suite``, ``--conditions`` and
    ``--json`` are shared with the other benchmarks)."""
    p.add_argument("paths", nargs="*", metavar="SEQUENCE", help="line-detect: sequence folders or dataset roots")
    p.add_argument(
        "--detectors", nargs="+", metavar="NAME", help="line-detect: registered line detectors (default lsd)"
    )
    p.add_argument("--stride", type=int, default=4, help="line-detect: every Nth frame (default 4)")
    p.add_argument("--cameras", nargs="+", default=["left"], choices=["left", "right"], help="line-detect: cameras")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        dest="sets",
        metavar="KEY=VALUE",
        help="line-detect: a detector setting, line_detector.NAME.KEY=VALUE or the shorthand NAME:KEY=VALUE "
        "(a TOML value, strings quoted), e.g. lsd:min_length=25 (repeatable)",
    )
    p.add_argument("--weights", help="line-detect: sold2-lite weights (adds sold2-lite next to lsd)")
    p.add_argument(
        "--cache", default=str(DEFAULT_CACHE), help="line-detect: cache root of --suite (default: %(default)s)"
    )
    p.add_argument("--split", choices=("eval", "train"), help="line-detect: only the suite's eval or train drives")
    p.add_argument("--allow-seen-worlds", action="store_true", help="line-detect: score learned detectors anyway")
    p.add_argument("--no-progress", action="store_true", help="line-detect: no progress bar")
