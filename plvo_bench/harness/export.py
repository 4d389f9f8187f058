"""``plvo-bench export --format sold2`` (alias ``export-sold2``): rendered drives -> SOLD2
fine-tuning dataset root (exact line labels).

Thin layer over :func:`plvo_bench.dataset.export_sold2.export_sold2`. Settings come from
``--config FILE.toml`` (strict: an unknown key is an error) with any flag given here on top.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from ..dataset.export_sold2 import ExportConfig, config_from_dict, export_sold2, load_config
from ..harness.suite_cache import add_suite_source, sources

# flag dest -> ExportConfig field (flags left out keep the config file's / default value)
FLAG_KEYS = {
    "conditions": "conditions",
    "size": "size",
    "cameras": "cameras",
    "min_length": "min_length_px",
    "merge_px": "merge_px",
    "nms": "nms",
    "max_junctions": "max_junctions",
    "val_fraction": "val_fraction",
    "val_worlds": "val_worlds",
    "seed": "seed",
    "name": "name",
}


def _world(text: str) -> int | str:
    """A world seed (integer) or a sequence name."""
    try:
        return int(text)
    except ValueError:
        return text


def config_from_args(args: argparse.Namespace) -> ExportConfig:
    base = load_config(args.config) if args.config else ExportConfig()
    values = dataclasses.asdict(base)
    for dest, key in FLAG_KEYS.items():
        v = getattr(args, dest)
        if v is not None:
            values[key] = v
    return config_from_dict(values, "command line")


def _cmd_export_sold2(args: argparse.Namespace) -> int:
    out = export_sold2(
        [Path(p) for p in sources(args, args.roots)],
        Path(args.out),
        config_from_args(args),
        overwrite=args.overwrite,
        progress=not args.no_progress,
    )
    m = json.loads((out / "export.json").read_text())
    c, s = m["counts"], m["counts"]["segments"]
    print(
        f"{out}: images train {c['images']['train']} / valid {c['images']['valid']} (worlds "
        f"{m['worlds']['train']} / {m['worlds']['valid']}); GT segments {s['gt_segments']} = dropped "
        f"{s['dropped_total']} + merged {s['merged']} + kept {s['kept']}; junctions {s['junctions']}; "
        f"config {out / m['sold2_config']}"
    )
    return 0


SOLD2_HELP = (
    "SOLD2 Wireframe-layout dataset root (images, L-CNN npz, h5 labels, dataset yaml) from rendered "
    "drives or suite caches (= export --format sold2)"
)
ROOTS_HELP = "rendered sequence folders, scenario outputs (out/tiny) or suite caches; every sequence below is exported"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export-sold2", help=SOLD2_HELP)
    p.add_argument("roots", nargs="*", metavar="ROOT", help=ROOTS_HELP)
    p.add_argument("--out", required=True, help="dataset root to write (SOLD2's DATASET_ROOT)")
    add_sold2_options(p)
    p.set_defaults(func=_cmd_export_sold2)


def add_sold2_options(p: argparse._ActionsContainer, prefix: str = "") -> None:
    """The SOLD2 export's options (``export-sold2``; ``export --format sold2``, ``prefix`` on their help)."""
    add_suite_source(p)
    p.add_argument(
        "--config",
        help=prefix + "TOML file with export keys (size, cameras, conditions, min_length_px, "
        "merge_px, nms, nms_cell_px, max_junctions, val_fraction, val_worlds, seed, name)",
    )
    p.add_argument("--conditions", nargs="+", help=prefix + "conditions to export (default: all rendered)")
    p.add_argument(
        "--size",
        nargs=2,
        type=int,
        metavar=("H", "W"),
        help=prefix + "training frame, sides multiples of 8 (default 512 512)",
    )
    p.add_argument("--cameras", nargs="+", choices=["left", "right"], help=prefix + "cameras to export (default: left)")
    p.add_argument(
        "--min-length",
        type=float,
        help=prefix + "drop segments shorter than this in the training frame (px; default: the GT's rule, 1/80 of the "
        "diagonal)",
    )
    p.add_argument("--merge-px", type=float, help=prefix + "junction cluster radius, at most 1.5 px (default 1.5)")
    p.add_argument(
        "--nms",
        choices=["off", "cell"],
        help=prefix
        + "'cell': one junction per 8x8 cell and at most --max-junctions, like SOLD2's pseudo-GT (default off)",
    )
    p.add_argument("--max-junctions", type=int, help=prefix + "junction cap with --nms cell (default 300)")
    p.add_argument("--val-fraction", type=float, help=prefix + "fraction of the worlds held out as valid (default 0.2)")
    p.add_argument(
        "--val-worlds",
        nargs="+",
        type=_world,
        metavar="SEED_OR_NAME",
        help=prefix + "held-out worlds: world (scenario) seeds or sequence names",
    )
    p.add_argument("--seed", type=int, help=prefix + "seed of the world split (default 0)")
    p.add_argument("--name", help=prefix + "h5 / yaml file stem (default plvo)")
    p.add_argument("--overwrite", action="store_true", help=prefix + "replace an export with other parameters")
    p.add_argument("--no-progress", action="store_true", help=prefix + "no progress bar")


SOLD2_DESTS = ("suite", "config", "overwrite", "no_progress", *FLAG_KEYS)  # options only --format sold2 takes
