"""``plvo-bench release write|verify``: argparse for :mod:`plvo_bench.dataset.release`."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..dataset.release import DEFAULT_LICENCE, DEFAULT_SPLITS, parse_fractions, verify_release, write_release
from ..harness.suite_cache import add_suite_source, sources


def _splits(args: argparse.Namespace) -> dict | None:
    named = {k: getattr(args, f"{k}_worlds") for k in ("train", "val", "test")}
    if any(v is not None for v in named.values()):
        return {k: v for k, v in named.items() if v is not None}
    return parse_fractions(args.fractions) if args.fractions else None


def _cmd_write(args: argparse.Namespace) -> int:
    out = write_release(
        sources(args, args.roots),
        Path(args.out),
        args.release_version,
        name=args.name,
        splits=_splits(args),
        seed=args.seed,
        licence=args.licence,
    )
    check = verify_release(out)
    print("\n".join(check.lines()[-1:]))
    print(f"written: {out} (release.json, DATASET_CARD.md, SHA256SUMS; read-only)")
    return 0 if check.ok else 2


def _cmd_verify(args: argparse.Namespace) -> int:
    check = verify_release(args.release)
    print("\n".join(check.lines()))
    return 0 if check.ok else 2


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("release", help="frozen, checksummed dataset releases (write, verify)")
    rs = p.add_subparsers(dest="release_command", metavar="ACTION", required=True)
    w = rs.add_parser("write", help="copy rendered sequences into a new versioned, checksummed, read-only release")
    w.add_argument("roots", nargs="*", metavar="SEQ_OR_ROOT", help="sequence folders, dataset roots or a cache")
    add_suite_source(w)
    w.add_argument("--out", required=True, help="the release folder to create (must not exist)")
    w.add_argument("--version", dest="release_version", required=True, help="release version, e.g. 1.0.0")
    w.add_argument("--name", default=None, help="release name (default: the --out folder's name)")
    w.add_argument("--licence", default=DEFAULT_LICENCE, help=f"licence of the data (default {DEFAULT_LICENCE})")
    w.add_argument("--seed", type=int, default=0, help="seed of the world shuffle for --fractions (default 0)")
    default = " ".join(f"{k}={v}" for k, v in DEFAULT_SPLITS.items())
    w.add_argument("--fractions", nargs="+", metavar="SPLIT=F", help=f"split fractions of the worlds ({default})")
    for k in ("train", "val", "test"):
        w.add_argument(f"--{k}-worlds", type=int, nargs="+", metavar="SEED", help=f"the worlds of '{k}' (by seed)")
    w.set_defaults(func=_cmd_write)
    v = rs.add_parser("verify", help="recompute a release's checksums (rc 2 on any mismatched, missing or extra file)")
    v.add_argument("release", help="release folder (or a copy of it)")
    v.set_defaults(func=_cmd_verify)
