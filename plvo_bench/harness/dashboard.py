"""``plvo-bench dashboard``: argparse for :func:`plvo_bench.html.dashboard.dashboard`
(report, leaderboard and nightly history pages in one self-contained folder)."""

from __future__ import annotations

import argparse
import os

from ..html.dashboard import dashboard


def _cmd(args: argparse.Namespace) -> int:
    index = dashboard(args.out, report=args.report, leaderboard=args.leaderboard, history=args.history)
    print(
        f"written: {index} ({', '.join(sorted(p.name for p in index.parent.glob('*.html')))}); "
        f"open file://{os.path.abspath(index)}"
    )
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("dashboard", help="static HTML dashboard (report, leaderboard, nightly history) in one folder")
    p.add_argument("--report", default=None, metavar="DIR", help="report folder (report.json) or the file itself")
    p.add_argument(
        "--leaderboard", default=None, metavar="DIR", help="leaderboard folder (leaderboard.json) or the file"
    )
    p.add_argument("--history", default=None, metavar="FILE", help="SQLite history of 'plvo-bench nightly'")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (self-contained, works offline)")
    p.set_defaults(func=_cmd)
