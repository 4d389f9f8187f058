"""``plvo-bench run|eval|methods``: argparse for :mod:`plvo_bench.runs.runner`."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..eval import trajectory as tr
from ..harness.config_args import add_config_args, config_from_args
from ..runs.runner import DEFAULT_OUT, eval_run, run_method
from ..vo.methods import MODES, SECTIONS, MethodsConfig
from ..vo.pipeline import MASKS
from ..vo.validate import check_config


def register(subparsers) -> None:
    p = subparsers.add_parser("run", help="run a VO method on a sequence, write a run dir")
    p.add_argument("method", help="VO method name (plvo-bench methods lists them)")
    p.add_argument("sequence", type=Path, help="rendered sequence folder, e.g. out/tiny/clear")
    p.add_argument("--mode", choices=MODES, default="both", help="features the VO uses: points, lines or both")
    p.add_argument("--mask", choices=MASKS, default="none", help="'gt': drop features on moving objects (GT mask)")
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help=f"run folder: new, empty, or a run of the same method and sequence (resumed; another "
        f"configuration of it needs --force); anything else is refused "
        f"(default: {DEFAULT_OUT}/SEQUENCE__METHOD__MODE__mask-MASK)",
    )
    p.add_argument("--align", choices=tr.ALIGNMENTS, default="none", help="trajectory alignment before the ATE")
    p.set_defaults(out_root=DEFAULT_OUT)  # what the CLI checks is writable when --out is not given
    _add_check_flags(p, "overwrite a run dir that holds a run of another configuration")
    add_config_args(p)
    p.set_defaults(func=_cmd_run)
    e = subparsers.add_parser("eval", help="recompute the metrics of a run dir")
    e.add_argument("run_dir", type=Path, help="run folder written by 'plvo-bench run'")
    e.add_argument("--align", choices=tr.ALIGNMENTS, default=None, help="trajectory alignment (default: the run's own)")
    _add_check_flags(e, "evaluate even if the sequence changed since the run")
    e.set_defaults(
        func=lambda a: print(_summary(eval_run(a.run_dir, align=a.align, verify=not a.no_verify, force=a.force)))
    )
    m = subparsers.add_parser("methods", help="list the VO methods 'run' accepts")
    add_config_args(m)
    m.set_defaults(func=_cmd_methods)


def _cmd_run(a: argparse.Namespace) -> None:
    """``run`` with the methods of ``--config`` / ``--set`` (checked before any work): the
    method's effective definition goes into run.json and the run's fingerprint."""
    cfg = config_from_args(a)
    print(
        run_method(
            a.method,
            a.sequence,
            a.mode,
            a.mask,
            a.out,
            methods=cfg,
            align=a.align,
            verify=not a.no_verify,
            force=a.force,
        )
    )


def _cmd_methods(a: argparse.Namespace) -> None:
    cfg = config_from_args(a)
    check_config(cfg, None, SECTIONS)  # every --set and every method the layers define or change
    print(_methods_text(cfg))


def _add_check_flags(p, force_help: str) -> None:
    p.add_argument(
        "--no-verify",
        action="store_true",
        help="skip the sequence checksum check (it is cached, so only the first run pays)",
    )
    p.add_argument("--force", action="store_true", help=force_help)


def _methods_text(cfg: MethodsConfig) -> str:
    return "\n".join(f"{n:24s} {d}" for n, d in cfg.names().items())


def _summary(m: dict) -> str:
    ate = m["trajectory"]["ate"]
    p, l = m["matching"]["points"], m["matching"]["lines"]
    return (
        f"{m['method']} {m['mode']} {m['condition']}: ATE rmse {ate['rmse']:.4f} m "
        f"(align {m['trajectory']['align']}), points D {p['detections']} M {p['matches']}, "
        f"lines D {l['detections']} M {l['matches']}, tracked "
        f"{m['tracking']['frames_tracked_pct']:.1f} %"
    )
