"""``plvo-bench nightly`` / ``baseline accept|compare``: argparse for :mod:`plvo_bench.suites.nightly`."""

from __future__ import annotations

import argparse
import sys

from ..eval.record import (
    DEFAULT_BASELINES,
)
from ..harness.config_args import add_config_args, config_from_args
from ..paths import project_file
from ..suites.cache import DEFAULT_CACHE
from ..suites.engines import ENGINES, EngineConfig
from ..suites.nightly import (
    DEFAULT_HISTORY,
    DEFAULT_OUT,
    EXIT_REGRESSION,
    _summary,
    accept_baseline,
    compare_record,
    nightly,
)


def _cmd_nightly(args: argparse.Namespace) -> int:
    cfg = EngineConfig(engine=args.engine, workers=args.workers, address=args.address, retries=args.retries)
    res = nightly(
        args.suite,
        args.cache,
        args.out,
        gate_path=args.gate,
        baseline=args.baseline,
        baselines=args.baselines,
        history=None if args.no_history else args.history,
        benchmarks=args.benchmarks,
        methods=args.methods,
        config=config_from_args(args),
        cfg=cfg,
        variant=args.variant,
    )
    print(_summary(res))
    if res.history_error:  # the record and the verdict stand; only the history row waits
        print(
            f"plvo-bench nightly: warning: history not updated ({res.history_error}); "
            "the record is queued and written by the next nightly",
            file=sys.stderr,
        )
    return EXIT_REGRESSION if res.failed else 0


def _cmd_compare(args: argparse.Namespace) -> int:
    res = compare_record(
        args.record, gate_path=args.gate, baseline=args.baseline, baselines=args.baselines, out=args.out
    )
    print(_summary(res))
    return EXIT_REGRESSION if res.failed else 0


def _cmd_accept(args: argparse.Namespace) -> int:
    print(accept_baseline(args.record, args.name, args.baselines, allow_overrides=args.allow_overrides))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("nightly", help="regression gate: run a suite, compare with an accepted baseline")
    p.add_argument(
        "suite",
        type=project_file,
        help="suite TOML file, e.g. suites/nightly.toml (a relative path absent here: the project's)",
    )
    p.add_argument(
        "--cache",
        default=str(DEFAULT_CACHE),
        help="dataset cache root (default: %(default)s, cache/ of the project root)",
    )
    p.add_argument(
        "--out",
        default=str(DEFAULT_OUT),
        help=f"records folder (default: {DEFAULT_OUT}, out/nightly of the project root)",
    )
    p.add_argument("--baseline", help="accepted baseline name under --baselines (default: the suite's name)")
    p.add_argument(
        "--baselines",
        default=str(DEFAULT_BASELINES),
        help="baselines folder (default: %(default)s, results/baselines of the project root)",
    )
    p.add_argument(
        "--gate",
        type=project_file,
        default=None,
        help="gate rules (default: the suite's [suite] gate, else suites/gate.toml)",
    )
    p.add_argument(
        "--history",
        default=str(DEFAULT_HISTORY),
        help="SQLite history (default: %(default)s, results/history.sqlite of the project root)",
    )
    p.add_argument("--no-history", action="store_true", help="do not add this run to the history")
    p.add_argument("--benchmarks", help="pytest-benchmark JSON (--benchmark-json, --benchmark-save-data)")
    p.add_argument("--methods", nargs="+", metavar="METHOD", help="instead of the suite's methods")
    add_config_args(p)
    p.add_argument("--variant", help="Mitsuba variant of the cached renders")
    p.add_argument(
        "--engine", choices=ENGINES, default="local", help="where the units run: local processes or a ray cluster"
    )
    p.add_argument("--workers", type=int, help="local workers (default: one per core)")
    p.add_argument("--address", help="ray: address of an existing cluster")
    p.add_argument("--retries", type=int, default=2, help="runs of a unit again after its worker died")
    p.set_defaults(func=_cmd_nightly)
    b = sub.add_parser("baseline", help="manage the nightly gate's accepted baselines")
    bs = b.add_subparsers(dest="baseline_command", metavar="BASELINE_COMMAND", required=True)
    a = bs.add_parser("accept", help="store a nightly record as a named baseline")
    a.add_argument("record", help="a record.json written by 'plvo-bench nightly'")
    a.add_argument("--name", help="baseline name (default: the record's suite name)")
    a.add_argument(
        "--baselines",
        default=str(DEFAULT_BASELINES),
        help="baselines folder (default: %(default)s, results/baselines of the project root)",
    )
    a.add_argument("--allow-overrides", action="store_true", help="accept a record made with --set")
    a.set_defaults(func=_cmd_accept)
    c = bs.add_parser("compare", help="gate an existing record against a baseline (new rules, other baseline)")
    c.add_argument("record", help="a record.json written by 'plvo-bench nightly'")
    c.add_argument("--baseline", help="accepted baseline name (default: the record's suite name)")
    c.add_argument(
        "--baselines",
        default=str(DEFAULT_BASELINES),
        help="baselines folder (default: %(default)s, results/baselines of the project root)",
    )
    c.add_argument(
        "--gate", type=project_file, default=None, help="gate rules (default: those the record was gated by)"
    )
    c.add_argument("--out", help="write flags.json and junit.xml here (default: print only)")
    c.set_defaults(func=_cmd_compare)
