"""``plvo-bench train-matcher``: argparse for :mod:`plvo_bench.jobs.train_matcher`."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..harness.suite_cache import add_suite_source
from ..jobs.train_matcher import NETS, TrainConfigError, install, load_config, run_training, suite_sources
from ..paths import project_file
from ..suites.spec import check_heldout, load_suite


def suite_args(args: argparse.Namespace) -> tuple[list, list]:
    """Training / validation sequences named by --suite / --val-suite (split train / eval
    unless --split / --val-split say otherwise); held-out worlds checked by the suites' rule."""
    if args.split and not args.suite:
        raise TrainConfigError("--split needs --suite")
    if args.val_split and not args.val_suite:
        raise TrainConfigError("--val-split needs --val-suite")
    split, val_split = args.split or "train", args.val_split or "eval"
    if args.suite and args.val_suite:  # before the cache is read: a wrong pairing fails at once
        tr, va = load_suite(args.suite), load_suite(args.val_suite)
        check_heldout(tr.split(split), va.split(val_split), va.path)
    train = suite_sources(args.suite, args.cache, split)[0] if args.suite else []
    val = suite_sources(args.val_suite, args.cache, val_split)[0] if args.val_suite else []
    return train, val


def data_args(cfg: dict[str, Any], args: argparse.Namespace) -> tuple[list, list]:
    """--suite / --val-suite sources, and ``cfg``'s data_dirs / val_dirs as --data / --val
    set them (a suite replaces the config's folders; --data / --val add folders back)."""
    train_src, val_src = suite_args(args)
    if args.data:
        cfg["data_dirs"] = list(args.data)
    elif train_src:
        cfg["data_dirs"] = []
    if args.val:
        cfg["val_dirs"] = list(args.val)
    elif val_src:
        cfg["val_dirs"] = []
    return train_src, val_src


def _cmd(args: argparse.Namespace) -> int:
    import torch

    cfg = load_config(args.config)
    train_src, val_src = data_args(cfg, args)
    if args.steps is not None:
        cfg["train"]["steps"] = args.steps
    out = Path(args.out) if args.out else Path("out") / "train_matcher" / args.net
    label_cache = args.label_cache
    if label_cache is None and (train_src or val_src):
        # beside the run folders (shared by both nets and every stage), never inside the
        # suite's dataset cache
        label_cache = out.parent / ".learned_cache"
    if args.data_only:
        summary = run_training(
            args.net, cfg, out, progress=not args.no_progress, cache_dir=label_cache,
            train_sources=train_src, val_sources=val_src, data_only=True,
        )  # fmt: skip
        for k, v in summary["train_labels"].items():
            print(f"{args.net}: {k} training pairs {v['pairs']} ({v['positive']} positive labels)")
        v = summary["val_labels"]
        t = summary["time_s"]["data"]
        print(f"{args.net}: validation pairs {v['pairs']} ({v['positive']} positive labels); data {t} s")
        return 0
    if not args.resume and (out / "last.pt").exists():
        raise TrainConfigError(f"{out / 'last.pt'} exists: pass --resume to continue it, or another --out")
    threads = torch.get_num_threads()
    rec = run_training(
        args.net, cfg, out, resume=args.resume, progress=not args.no_progress, cache_dir=label_cache,
        train_sources=train_src, val_sources=val_src,
    )  # fmt: skip
    torch.set_num_threads(threads)
    v = rec["val"]
    sel = rec.get("selected")
    picked = f" (step {sel['step']} of {rec['step']}, stage {sel['stage']}, best {sel['select']})" if sel else ""
    print(
        f"{args.net}: val precision {v['precision']:.3f} recall {v['recall']:.3f} "
        f"({rec['val_labels']['pairs']} held-out pairs); weights {out / 'model.pt'}{picked}"
    )
    for name, b in rec["val_baselines"].items():
        print(f"  baseline {name}: precision {b['precision']:.3f} recall {b['recall']:.3f}")
    if args.install:
        for p in install(out, args.net):
            print(f"installed {p}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "train-matcher",
        help="train the P-point (points) or L-point (lines) matching network",
        description="Train the paper's P-point or L-point attention-GNN matcher on rendered drives "
        "(pairs labelled from depth + poses, and homography-warped rendered frames for a "
        "pre-training stage), validate on held-out worlds and keep the best validation step.",
    )
    p.add_argument("--net", required=True, choices=sorted(NETS), help="which learned matcher to train")
    p.add_argument(
        "--config",
        default="cpu",
        help="built-in 'cpu' (default, ~10-15 min per net on 2 cores), 'gpu', 'cpu-scale' "
        "(homography pre-training + 3D-GT fine-tune on suites/train.toml, ~1.5 h for both nets "
        "on 2 cores, estimated), 'cpu-session' (the same on suites/matchers.toml: 9 training + 3 "
        "validation worlds, 10,000 steps, about an hour), "
        "'gpu-scale', or a .toml/.json file",
    )
    p.add_argument("--data", nargs="+", metavar="DIR", help="training dataset roots (default: the config's data_dirs)")
    p.add_argument("--val", nargs="+", metavar="DIR", help="held-out validation roots (default: the config's val_dirs)")
    add_suite_source(p)  # --suite / --cache / --split: the training sequences of a suite
    helps = {
        "suite": "training worlds: this suite's sequences in --cache (split train unless --split)",
        "split": "split of --suite to train on (default train)",
    }
    for action in p._actions:
        action.help = helps.get(action.dest, action.help)
    p.add_argument(
        "--val-suite",
        metavar="SUITE",
        type=project_file,
        help="held-out validation worlds from this suite's sequences in --cache (split eval unless --val-split)",
    )
    p.add_argument("--val-split", choices=["eval", "train"], default=None, help="split of --val-suite (default eval)")
    p.add_argument("--out", help="run folder (default: out/train_matcher/NET)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    p.add_argument("--steps", type=int, help="override train.steps, the total (e.g. to extend a run with --resume)")
    p.add_argument(
        "--label-cache",
        help="feature/label cache folder (default: ROOT/.learned_cache per dataset root; with --suite / "
        "--val-suite: .learned_cache beside --out)",
    )
    p.add_argument("--data-only", action="store_true", help="build the feature/label caches and exit")
    p.add_argument("--install", action="store_true", help="copy the weights into plvo_bench/learned/weights/")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd)
