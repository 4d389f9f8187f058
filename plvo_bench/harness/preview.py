"""``plvo-bench preview``: argparse for :func:`plvo_bench.viz.preview.make_preview`."""

from __future__ import annotations

import argparse

from ..viz.preview import make_preview


def _cmd_preview(args: argparse.Namespace) -> int:
    path = make_preview(args.sequence, args.out, args.frame)
    print(f"preview written to {path}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("preview", help="PNG contact sheet: one frame under each condition with GT lines + depth")
    p.add_argument("sequence", help="rendered sequence folder, e.g. out/default")
    p.add_argument("--frame", type=int, help="frame index (default: the middle one)")
    p.add_argument("--out", help="PNG path (default: SEQUENCE/preview.png)")
    p.set_defaults(func=_cmd_preview)
