"""``plvo-bench orb-vocab``: argparse for :mod:`plvo_bench.vo.orbslam3_runner`."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..vo.orb_vocab import parse_vocabulary, vocab_info
from ..vo.orbslam3_runner import VOCAB_DEFAULTS, train_from_sequences


def _cmd_orb_vocab(a: argparse.Namespace) -> int:
    path = train_from_sequences(
        a.sequences,
        out=a.out,
        k=a.k,
        levels=a.levels,
        seed=a.seed,
        stride=a.stride,
        max_images=a.max_images,
        max_features_per_image=a.max_features,
        cache_dir=a.cache_dir,
    )
    v, info = parse_vocabulary(path), vocab_info(path)
    print(
        f"{path}: {v.n_words} words, {len(v.parents)} nodes, k={v.k} L={v.levels}, "
        f"{info.get('n_images', '?')} images, {info.get('n_descriptors', '?')} descriptors, "
        f"trained in {info.get('train_s', '?')} s (not the stock ORBvoc.txt)"
    )
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "orb-vocab",
        help="train an ORBvoc.txt-format vocabulary for ORB-SLAM3 from rendered frames",
        description="Train a DBoW2/ORB-SLAM text vocabulary (hierarchical k-majority tree over ORB "
        "descriptors, idf weights) from the left frames of SEQUENCE dirs. Cached by "
        "content hash; the result is NOT the stock ORBvoc.txt.",
    )
    p.add_argument("sequences", nargs="+", type=Path, metavar="SEQUENCE", help="rendered sequence folders")
    p.add_argument("--out", type=Path, default=None, help="also write the vocabulary here")
    p.add_argument("--k", type=int, default=VOCAB_DEFAULTS["k"], help="branching factor (2..20)")
    p.add_argument("--levels", type=int, default=VOCAB_DEFAULTS["levels"], help="tree depth L")
    p.add_argument("--seed", type=int, default=VOCAB_DEFAULTS["seed"], help="k-means seed")
    p.add_argument("--stride", type=int, default=VOCAB_DEFAULTS["stride"], help="use every N-th frame")
    p.add_argument(
        "--max-images", type=int, default=VOCAB_DEFAULTS["max_images"], help="at most this many frames per sequence"
    )
    p.add_argument(
        "--max-features", type=int, default=VOCAB_DEFAULTS["max_features_per_image"], help="ORB features per frame"
    )
    p.add_argument(
        "--cache-dir",
        type=Path,
        default=None,
        help="default $PLVO_BENCH_CACHE/orbvocab or ~/.cache/plvo-bench/orbvocab",
    )
    p.set_defaults(func=_cmd_orb_vocab)
