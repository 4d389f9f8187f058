"""``plvo-bench report``: argparse for :func:`plvo_bench.jobs.report.make_report`."""

from __future__ import annotations

from pathlib import Path

from ..jobs.report import make_report


def register(subparsers) -> None:
    p = subparsers.add_parser("report", help="tables and plots from run dirs")
    p.add_argument("runs", nargs="+", type=Path, metavar="RUN", help="run folders written by 'plvo-bench run'")
    p.add_argument("--out", type=Path, required=True, help="report folder to write (report.md, tables, plots)")
    p.add_argument("--frame", type=int, default=None, help="frame of the match images")
    p.set_defaults(func=lambda a: print(make_report(a.runs, a.out, match_frame=a.frame)))
