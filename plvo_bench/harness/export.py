"""``plvo-bench export-sold2``: rendered drives -> SOLD2 fine-tuning dataset (exact line labels).

Thin layer over :func:`plvo_bench.dataset.export_sold2.export_sold2`.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from ..dataset.export_sold2 import ExportError, export_sold2


def _split_arg(args) -> dict | None:
    if args.val_sequences:
        val = list(dict.fromkeys(args.val_sequences))
        train = [Path(r).name for r in args.sequence if Path(r).name not in val]
        return {"train": train, "val": val}
    if args.val_fraction is None:
        return None
    if not 0.0 <= args.val_fraction < 1.0:
        raise ExportError("--val-fraction", f"expected a fraction in [0, 1), got {args.val_fraction}")
    return {"train": 1.0 - args.val_fraction, "val": args.val_fraction}


def _cmd_export_sold2(args) -> int:
    out = export_sold2([Path(p) for p in args.sequence], Path(args.out), conditions=args.conditions,
                       size=tuple(args.size), cameras=tuple(args.cameras),
                       min_length_px=args.min_length, merge_px=args.merge_px, split=_split_arg(args),
                       seed=args.seed, name=args.name, overwrite=args.overwrite,
                       progress=not args.no_progress)
    import json

    m = json.loads((out / "export.json").read_text())
    c = m["counts"]
    print(f"{out}: {c['images']} images, {c['label_sets']} label sets, {c['lines']} lines, "
          f"{c['junctions']} junctions; splits {m['split_counts']}; labels {out / m['h5']}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export-sold2", help="SOLD2 fine-tuning dataset (images + h5 labels) from "
                                            "rendered sequences, labels = exact GT lines")
    p.add_argument("sequence", nargs="+", metavar="SEQUENCE_ROOT",
                   help="rendered sequence folder(s) holding <condition>/ subfolders, e.g. out/tiny")
    p.add_argument("--out", required=True, help="dataset folder to write")
    p.add_argument("--conditions", nargs="+", help="conditions to export (default: all rendered)")
    p.add_argument("--size", nargs=2, type=int, default=[512, 512], metavar=("H", "W"),
                   help="training frame, sides multiples of 8 (default 512 512)")
    p.add_argument("--cameras", nargs="+", default=["left"], choices=["left", "right"])
    p.add_argument("--min-length", type=float, default=8.0,
                   help="drop segments shorter than this in the resized frame (px, default 8)")
    p.add_argument("--merge-px", type=float, default=1.5,
                   help="merge endpoints closer than this into one junction (px, default 1.5)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--val-fraction", type=float, help="random val fraction by frame (default 0.1)")
    g.add_argument("--val-sequences", nargs="+", metavar="NAME",
                   help="split by sequence: these sequence names are val, the rest train")
    p.add_argument("--seed", type=int, default=0, help="seed of the random split (default 0)")
    p.add_argument("--name", default="plvo_sold2", help="h5 file stem / SOLD2 dataset name")
    p.add_argument("--overwrite", action="store_true", help="replace an export with other parameters")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cmd_export_sold2)
