"""``--suite`` / ``--cache`` sources shared by the commands that read suite caches."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import PlvoError
from ..paths import project_file
from ..suites.cache import DEFAULT_CACHE, SPLITS, suite_sequences


def add_suite_source(p: argparse.ArgumentParser) -> None:
    """``--suite`` / ``--cache`` / ``--split``: read a suite's sequences from the cache."""
    p.add_argument(
        "--suite",
        metavar="SUITE",
        type=project_file,
        help="also read this suite's sequences from the cache (current keys)",
    )
    p.add_argument("--cache", default=str(DEFAULT_CACHE), help=f"cache root of --suite (default: {DEFAULT_CACHE})")
    p.add_argument("--split", choices=SPLITS, default=None, help="only the suite's eval or train drives")


def sources(args: argparse.Namespace, positional: list[str] | None) -> list[Path | str]:
    """Positional sequence folders / roots, then the ``--suite`` ones; at least one."""
    out: list[Path | str] = list(positional or [])
    if getattr(args, "suite", None):
        out += suite_sequences(args.suite, args.cache, args.split)
    elif getattr(args, "split", None):
        raise PlvoError("--split needs --suite")
    if not out:
        raise PlvoError("no sequences: give sequence folders / dataset roots, or --suite SUITE")
    return out
