"""``plvo-bench leaderboard``: argparse for :func:`plvo_bench.jobs.leaderboard.leaderboard`."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..eval.leaderboard_md import to_markdown
from ..eval.matcher_bench import CROSS_CONDITIONS, CROSS_GAPS
from ..harness.config_args import add_config_args, config_from_args
from ..harness.suite_cache import add_suite_source, sources
from ..jobs.leaderboard import DEFAULT_OUT, exit_status, leaderboard, leaderboard_rows


def _cmd(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    pts, lns = leaderboard_rows(cfg, args.methods)
    data = leaderboard(
        sources(args, args.sequences),
        args.out,
        gap=args.gap,
        max_pairs=args.max_pairs,
        progress=not args.no_progress,
        point_entries=pts,
        line_entries=lns,
        matchers=args.matcher or (),
        plugin_specs=args.plugin or (),
        config=cfg,
        cross_conditions=args.cross_conditions,
        cross_gaps=args.cross_gaps,
        external_matches=args.external_matches or (),
    )
    print(to_markdown(data))
    print(f"written: {Path(args.out) / 'leaderboard.md'} (+ .json, .png, .html), {data['wall_s']:.1f} s")
    return exit_status(data)


EPILOG = (
    "exit status: 0 every row ranked; 1 the leaderboard is written but a row failed (a plug-in that "
    "failed to load, raised or broke the interface: 'failed: REASON' in the .json/.md/.html); 2 bad "
    "input, nothing written"
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "leaderboard", help="matcher-only precision/recall on the same detections (no VO)", epilog=EPILOG
    )
    p.add_argument(
        "sequences",
        nargs="*",
        metavar="SEQ_OR_ROOT",
        help="sequence folders, or dataset roots (e.g. out/default) that expand to them (or --suite)",
    )
    add_suite_source(p)
    p.add_argument("--out", default=str(DEFAULT_OUT), help=f"output folder (default: {DEFAULT_OUT})")
    p.add_argument("--gap", type=int, default=1, help="frame gap of the pairs (default 1)")
    p.add_argument("--max-pairs", type=int, default=None, help="at most N pairs per sequence, evenly spread")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--methods",
        nargs="+",
        default=None,
        metavar="METHOD",
        help="built-in rows only from these VO methods (default: every default row)",
    )
    p.add_argument(
        "--matcher",
        action="append",
        metavar="NAME",
        help="also rank this plug-in matcher or VO method (repeatable; see plvo_bench/plugins.py)",
    )
    p.add_argument(
        "--plugin",
        action="append",
        metavar="MODULE:OBJECT",
        help="load a plug-in register(api) besides the installed 'plvo_bench.plugins' entry points",
    )
    p.add_argument(
        "--cross-conditions",
        nargs="*",
        default=list(CROSS_CONDITIONS),
        metavar="CONDITION",
        help="conditions whose frames are paired with the clear frames of the same drive for the "
        "cross-condition tracks (none given: no tracks)",
    )
    p.add_argument(
        "--cross-gaps",
        nargs="+",
        type=int,
        default=list(CROSS_GAPS),
        metavar="N",
        help="frame gaps of the cross-condition tracks: clear frame i against frame i + N",
    )
    p.add_argument(
        "--external-matches",
        action="append",
        metavar="NAME=FILE.npz",
        help="score an outside system's matches file (plvo-matches-1) as the row 'NAME [external]' "
        "(repeat per sequence; docs/leaderboard.md)",
    )
    add_config_args(p)
    p.set_defaults(func=_cmd)
