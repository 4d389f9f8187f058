"""``plvo-bench export``, ``view`` and ``score``: formats VO tools read, a rerun.io recording,
and outside systems' trajectories scored like built-in runs (thin layer, see the modules named)."""

from __future__ import annotations

import argparse
import json

from ..dataset.export import FORMATS, ExportOptions, export_path
from ..errors import PlvoError
from ..eval.external import FRAMES, TRAJ_FORMATS
from ..eval.trajectory import ALIGNMENTS
from ..runs.external import score_external
from ..vo.methods import MODES
from .export import SOLD2_DESTS, SOLD2_HELP, _cmd_export_sold2, add_sold2_options


def _cmd_export(args: argparse.Namespace) -> int:
    if args.format == "sold2":
        args.roots = args.path
        return _cmd_export_sold2(args)
    given = [d for d in SOLD2_DESTS if getattr(args, d, None) not in (None, False)]
    if given:
        raise PlvoError(f"export --format {args.format}: --{given[0].replace('_', '-')} is an option of --format sold2")
    if len(args.path) != 1:
        raise PlvoError(f"export --format {args.format}: expected one SEQUENCE|RUN folder, got {len(args.path)}")
    args.path = args.path[0]
    opts = ExportOptions(
        imu=not args.no_imu, imu_rate_hz=args.imu_rate, imu_seed=args.imu_seed, kitti_sequence=args.kitti_sequence
    )
    out = export_path(args.path, args.out, args.format, opts)
    info = out / "export.json"
    extra = ""
    if info.is_file() and "imu" in (m := json.loads(info.read_text())):
        c = m["imu"]["check"]
        extra = f"; imu0 {c['rate_hz']:g} Hz, seed {m['imu']['seed']}"
        extra += f", dead-reckoning error {c['max_position_error_m']:.1e} m"
    print(f"{out}: {args.format} export of {args.path}{extra}")
    return 0


def _cmd_view(args: argparse.Namespace) -> int:
    # rerun-sdk (extra 'viewer') takes ~0.5 s to import and is optional: loaded only here
    # (tests/test_imports.py HEAVY needs "rerun")
    from ..viz.rerun_view import view

    out = view(args.path, args.rrd, spawn=args.spawn)
    print(f"{out}: open it with 'rerun {out}'")
    return 0


def _cmd_score(args: argparse.Namespace) -> int:
    out = score_external(
        args.trajectory,
        args.sequence,
        args.out,
        name=args.name,
        fmt=args.format,
        frame=args.frame,
        mode=args.mode,
        align=args.align,
    )
    ate = json.loads((out / "metrics.json").read_text())["trajectory"]["ate"]
    print(f"{out}: {args.name} [external] ATE RMSE {ate['rmse']:.4f} m over {ate['n']} poses")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export",
        help="a sequence or run folder in a format VO tools read (EuRoC, KITTI, ROS 2 bag), or SOLD2 training data",
    )
    p.add_argument(
        "path",
        nargs="*",
        metavar="SEQUENCE|RUN|ROOT",
        help="rendered sequence folder, or a run folder of 'plvo-bench run'; sold2: sequence folders, scenario "
        "outputs or suite caches (every sequence below, or --suite)",
    )
    p.add_argument(
        "--format",
        required=True,
        choices=(*FORMATS, "sold2"),
        help="euroc, kitti, rosbag2 (sqlite3) or mcap; sold2: " + SOLD2_HELP,
    )
    p.add_argument("--out", required=True, help="folder to write (new or empty; a bag's folder for rosbag2 / mcap)")
    p.add_argument("--no-imu", action="store_true", help="leave imu0 out of EuRoC and bag exports (default: with it)")
    p.add_argument(
        "--imu-rate",
        type=float,
        default=None,
        help="IMU rate in Hz (default: the least >= 200 Hz that fits the frames)",
    )
    p.add_argument("--imu-seed", type=int, default=None, help="IMU noise seed (default: from the scenario seed)")
    p.add_argument("--kitti-sequence", type=int, default=0, help="KITTI sequence number NN, 0..99 (default: 0)")
    add_sold2_options(p.add_argument_group("--format sold2 (docs/sold2-export.md)"), prefix="sold2: ")
    p.set_defaults(func=_cmd_export)

    p = sub.add_parser("view", help="a sequence or run folder as a rerun.io recording (.rrd)")
    p.add_argument("path", metavar="SEQUENCE|RUN", help="rendered sequence folder or run folder")
    p.add_argument("--rrd", default=None, help="recording to write (default: RUN/view.rrd; required for a sequence)")
    p.add_argument("--spawn", action="store_true", help="open the recording in the rerun viewer when written")
    p.set_defaults(func=_cmd_view)

    p = sub.add_parser("score", help="score an outside system's trajectory file like a built-in run (external row)")
    p.add_argument("trajectory", help="TUM, KITTI or EuRoC csv trajectory file")
    p.add_argument("sequence", help="rendered sequence folder the trajectory was estimated on")
    p.add_argument("--out", required=True, help="run folder to write (new or empty, or this system's earlier one)")
    p.add_argument("--name", required=True, help="the system's name (the report row, marked [external])")
    p.add_argument(
        "--format",
        choices=TRAJ_FORMATS,
        default=None,
        help="default: from the file name (.csv euroc, .kitti / NN.txt kitti, else tum)",
    )
    p.add_argument(
        "--frame",
        choices=FRAMES,
        default=None,
        help="poses in the world, or relative to the first camera (default: first for KITTI, else world)",
    )
    p.add_argument(
        "--mode", choices=MODES, default="both", help="the features it used: the report's column (default: both)"
    )
    p.add_argument("--align", choices=ALIGNMENTS, default="none", help="trajectory alignment (default: none)")
    p.set_defaults(func=_cmd_score)
