"""``plvo-bench all``: argparse for :func:`plvo_bench.jobs.main.main_job`."""

from __future__ import annotations

import argparse

from ..harness.config_args import add_config_args, config_from_args
from ..jobs.main import main_job
from ..jobs.render import DEFAULT_OUT
from ..paths import project_file


def _cmd_all(args: argparse.Namespace) -> int:
    _, failed = main_job(
        args.scenario,
        args.out,
        conditions=args.conditions,
        frames=args.frames,
        quality=args.quality,
        methods=args.methods,
        results=args.results,
        force=args.force,
        verify=not args.no_verify,
        config=config_from_args(args),
    )
    return 3 if failed else 0  # the report is written either way; CI sees the failure


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("all", help="render + preview + run the method suite on every condition + report")
    p.add_argument(
        "scenario",
        type=project_file,
        help="scenario TOML file, e.g. scenarios/default.toml (a relative path absent here: the project's)",
    )
    p.add_argument(
        "--out", default=str(DEFAULT_OUT), help=f"dataset/run root (default: {DEFAULT_OUT}, out/ of the project root)"
    )
    p.add_argument("--conditions", nargs="+", metavar="NAME", help="subset of the scenario's conditions (default: all)")
    p.add_argument("--frames", type=int, help="only the first N frames")
    p.add_argument(
        "--quality", choices=("preview", "full"), default="full", help="render settings: quick preview or full quality"
    )
    p.add_argument("--methods", nargs="+", metavar="METHOD", help="subset of the suite (default: all available)")
    p.add_argument("--results", help="also copy the report folder here (e.g. results/default)")
    p.add_argument(
        "--force",
        action="store_true",
        help="redo runs that already have metrics.json (also those of another configuration) "
        "and render anew sequences rendered from other settings or code",
    )
    p.add_argument("--no-verify", action="store_true", help="skip the checksum check of each sequence before its runs")
    add_config_args(p)
    p.set_defaults(func=_cmd_all)
