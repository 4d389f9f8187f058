"""``plvo-bench render``: argparse for :func:`plvo_bench.jobs.render.render_scenario`."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..jobs.render import DEFAULT_OUT, render_scenario
from ..paths import project_file
from ..scenario import load_scenario


def _cmd_render(args: argparse.Namespace) -> int:
    stats = render_scenario(
        args.scenario, args.out, conditions=args.conditions, frames=args.frames, quality=args.quality, force=args.force
    )
    for name, st in stats.items():
        ratio = f"{st.overhead_ratio:.2f}" if st.overhead_ratio else "-"
        print(
            f"{name}: rendered {st.frames_rendered}, skipped {st.frames_skipped} (already done), overhead ratio {ratio}"
        )
    sc = load_scenario(args.scenario)
    print(f"sequences in {Path(args.out) / sc.name}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("render", help="render a scenario's stereo drive under its conditions (resumable)")
    p.add_argument(
        "scenario",
        type=project_file,
        help="scenario TOML file, e.g. scenarios/default.toml (a relative path absent here: the project's)",
    )
    p.add_argument(
        "--out", default=str(DEFAULT_OUT), help=f"dataset root (default: {DEFAULT_OUT}, out/ of the project root)"
    )
    p.add_argument("--conditions", nargs="+", metavar="NAME", help="subset of the scenario's conditions")
    p.add_argument("--frames", type=int, help="render only the first N frames")
    p.add_argument(
        "--quality", choices=("preview", "full"), default="full", help="render settings: quick preview or full quality"
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="render anew a sequence folder rendered from other settings or code (else refused)",
    )
    p.set_defaults(func=_cmd_render)
