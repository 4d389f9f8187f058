"""``plvo-bench results-readme``: argparse for :mod:`plvo_bench.bench.results_readme`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..bench.results_readme import results_readme_command


def _cmd(a: argparse.Namespace) -> int:
    code, msg = results_readme_command(a.results, check=a.check)
    print(msg, file=sys.stderr if code else sys.stdout)
    return code


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("results-readme", help="write results/README.md (every measured table) from results/*.json")
    p.add_argument("--results", type=Path, default=Path("results"), help="results folder (default: results)")
    p.add_argument("--check", action="store_true", help="write nothing; exit 1 with a diff when README.md is stale")
    p.set_defaults(func=_cmd)
