"""``plvo-bench train-detector``: argparse for :mod:`plvo_bench.jobs.train_detector`."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..harness.suite_cache import add_suite_source
from ..harness.train import data_args
from ..jobs.train_detector import DEFAULT_OUT, _fmt, install, load_config, run_training
from ..jobs.train_matcher import TrainConfigError
from ..paths import check_writable_dir, project_file


def _cmd(args: argparse.Namespace) -> int:
    import torch

    cfg = load_config(args.config)
    if args.steps is not None:
        if args.steps < 1:
            raise TrainConfigError(f"--steps: expected an integer >= 1, got {args.steps}")
        cfg["train"]["steps"] = args.steps
    train_src, val_src = data_args(cfg, args)
    out = Path(args.out) if args.out else DEFAULT_OUT
    check_writable_dir(out)
    if not args.resume and (out / "last.pt").exists():
        raise TrainConfigError(f"{out / 'last.pt'} exists: pass --resume to continue it, or another --out")
    threads = torch.get_num_threads()
    rec = run_training(
        cfg, out, resume=args.resume, progress=not args.no_progress, train_sources=train_src, val_sources=val_src
    )
    torch.set_num_threads(threads)
    sel = rec.get("selected")
    picked = f" (step {sel['step']} of {rec['step']}, best {sel['select']})" if sel else ""
    print(f"sold2-lite: val {_fmt(rec['val'])} ({rec['data']['val_images']} held-out images)")
    print(f"  baseline lsd: {_fmt(rec['val_baselines']['lsd'])}")
    print(f"weights {out / 'model.pt'}{picked}; {rec['elapsed_s']} s of training steps")
    if args.install:
        for p in install(out):
            print(f"installed {p}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "train-detector",
        help="train the learned line detector (sold2-lite: junction + line-heatmap network) on rendered GT",
        description="Train the SOLD2-class line detector 'sold2-lite' on rendered drives (labels from the exact 2D "
        "GT lines), validate its detection precision / recall on held-out worlds and keep the best step.",
    )
    p.add_argument("--config", default="cpu", help="built-in 'cpu' (default) or a .toml/.json file")
    p.add_argument("--data", nargs="+", metavar="DIR", help="training dataset roots (default: the config's data_dirs)")
    p.add_argument("--val", nargs="+", metavar="DIR", help="held-out validation roots (default: the config's val_dirs)")
    add_suite_source(p)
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
        help="held-out validation worlds: this suite's sequences in --cache",
    )
    p.add_argument("--val-split", choices=["eval", "train"], default=None, help="split of --val-suite (default eval)")
    p.add_argument("--out", help=f"run folder (default: {DEFAULT_OUT})")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    p.add_argument("--steps", type=int, help="override train.steps, the total (e.g. to extend a run with --resume)")
    p.add_argument("--install", action="store_true", help="copy the weights into plvo_bench/learned/weights/")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd)
