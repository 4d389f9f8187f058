"""Thin command-line layer: every command is a library function under plvo_bench.harness.

Each harness module exposes ``register(subparsers)``; this file only collects them and
turns :class:`PlvoError` into one clear line on stderr (exit code 2) instead of a
traceback.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import sys

from .errors import PlvoError

# Order is the order shown by --help.
COMMAND_MODULES = (
    "plvo_bench.harness.render_job",  # render
    "plvo_bench.harness.preview",  # preview
    "plvo_bench.harness.main_job",  # all
    "plvo_bench.harness.bench",  # bench render|vo|matcher
    "plvo_bench.harness.run",  # run, eval, methods
    "plvo_bench.harness.report",  # report
    "plvo_bench.harness.leaderboard",  # leaderboard (matcher-only precision / recall)
    "plvo_bench.harness.orbslam",  # orb-vocab
    "plvo_bench.harness.train",  # train-matcher
    "plvo_bench.harness.export",  # export-sold2
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="plvo-bench",
        description="Stereo point+line VO benchmark on Mitsuba-rendered drives under clear/fog/night/glare.")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name == name:  # the optional module itself is absent; a broken import still raises
                continue
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(levelname)s %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return 1
    try:
        result = args.func(args)
    except PlvoError as e:
        print(f"plvo-bench {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"plvo-bench {args.command}: interrupted; finished work is kept, rerun to resume",
              file=sys.stderr)
        return 130
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
