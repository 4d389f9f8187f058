"""``plvo-bench train-matcher``: train the P-point or L-point network on rendered drives.

Library functions first (:func:`load_config`, :func:`run_training`, :func:`baselines`,
:func:`install`), a thin CLI on top. A config (TOML or JSON, or the built-in names
``cpu`` / ``gpu``) has two sections, ``[train]`` (:data:`~plvo_bench.learned.train.
DEFAULT_CONF`) and ``[data]`` (:data:`~plvo_bench.learned.data.DEFAULT_CONF`),
and the dataset roots ``data_dirs`` / ``val_dirs``. Validation numbers come from the
``val_dirs`` worlds only (rendered from seeds never used for training).
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import time
import tomllib
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from ..atomic import write_json
from ..errors import ConfigError, PlvoError
from ..registry import merge_config

# plvo_bench.learned.* and torch are imported inside the functions that use them: they
# import torch (~1 s), and the CLI imports this module for every command's --help.

log = logging.getLogger(__name__)

CONFIG_DIR = Path(__file__).resolve().parents[1] / "learned" / "configs"
BUILTIN_CONFIGS = {"cpu": CONFIG_DIR / "train_cpu.toml", "gpu": CONFIG_DIR / "train_gpu.toml"}
NETS = {"points": "point_gnn", "lines": "line_gnn"}
TOP_KEYS = {"train", "data", "data_dirs", "val_dirs"}


class TrainConfigError(PlvoError):
    pass


def _check_section(
    values: Any, defaults: dict[str, Any], ranges: dict[str, tuple[float, float]], file: str, section: str
) -> dict[str, Any]:
    """The one strict check every component uses (unknown key, type, finite and in range),
    reported against the file; returns only what the file sets (defaults merge later)."""
    if not isinstance(values, dict):
        raise TrainConfigError(f"{file}: key '{section}': expected a table, got {type(values).__name__}")
    try:
        merge_config(
            "training config",
            defaults,
            values,
            _prefix=f"{section}.",
            ranges={f"{section}.{k}": r for k, r in ranges.items()},
        )
    except ConfigError as e:
        raise TrainConfigError(f"{file}: {e}") from None
    return dict(values)


def load_config(source: str | Path | dict | None = "cpu") -> dict[str, Any]:
    """Read and validate a training config -> {train, data, data_dirs, val_dirs, source}.

    ``source``: ``cpu`` / ``gpu`` (built-in), a ``.toml`` / ``.json`` path, a dict, or
    None (= ``cpu``). Unknown keys and wrong types raise :class:`TrainConfigError` naming
    the file and the key."""
    from ..learned import data as learned_data
    from ..learned import train as learned_train

    if source is None:
        source = "cpu"
    if isinstance(source, dict):
        raw, file = dict(source), "<config>"
    else:
        path = BUILTIN_CONFIGS.get(str(source), Path(source))
        file = str(path)
        if not path.is_file():
            raise TrainConfigError(
                f"{file}: config not found (expected a .toml/.json file or one of {sorted(BUILTIN_CONFIGS)})"
            )
        text = path.read_text()
        try:
            raw = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
        except (json.JSONDecodeError, tomllib.TOMLDecodeError) as e:
            raise TrainConfigError(f"{file}: not valid {'JSON' if path.suffix == '.json' else 'TOML'}: {e}") from None
    unknown = set(raw) - TOP_KEYS
    if unknown:
        raise TrainConfigError(f"{file}: unknown key(s) {sorted(unknown)}; expected some of {sorted(TOP_KEYS)}")
    train = _check_section(raw.get("train", {}), learned_train.DEFAULT_CONF, learned_train.CONF_RANGES, file, "train")
    data = _check_section(raw.get("data", {}), learned_data.DEFAULT_CONF, learned_data.CONF_RANGES, file, "data")
    dirs = {}
    for k in ("data_dirs", "val_dirs"):
        v = raw.get(k, [])
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
            raise TrainConfigError(f"{file}: key '{k}': expected a list of folder paths, got {v!r}")
        dirs[k] = v
    if "lpoints" in train:
        raise TrainConfigError(
            f"{file}: key 'train.lpoints': set L-point sampling in [data] lpoints "
            "(it is saved with the network from there)"
        )
    return {"train": train, "data": data, **dirs, "source": file}


# ----------------------------------------------------------------------------- metrics


def match_metrics(pred0: list[np.ndarray], gt0: list[np.ndarray]) -> dict[str, float]:
    """Precision / recall of predicted matches (index or -1 per point of image 0) against
    labels; points labelled ignore (-2) count neither way (same rule as
    :func:`plvo_bench.learned.train.evaluate`)."""
    tp = n_pred = n_gt = 0
    for p, g in zip(pred0, gt0):
        known = g != -2
        tp += int(((p == g) & (p >= 0) & known).sum())
        n_pred += int(((p >= 0) & known).sum())
        n_gt += int((g >= 0).sum())
    return {"precision": tp / max(n_pred, 1), "recall": tp / max(n_gt, 1), "n_pred": n_pred, "n_gt": n_gt}


def mnn_predictions(pairs) -> list[np.ndarray]:
    """Mutual nearest neighbours of the (L2-normalised) descriptors: the matcher-free baseline."""
    out = []
    for p in pairs:
        m0 = np.full(len(p.keypoints0), -1, np.int64)
        if len(p.keypoints0) and len(p.keypoints1):
            s = p.descriptors0 @ p.descriptors1.T
            a, b = s.argmax(1), s.argmax(0)
            mutual = b[a] == np.arange(len(a))
            m0[mutual] = a[mutual]
        out.append(m0)
    return out


def lighterglue_predictions(pairs) -> list[np.ndarray]:
    """LighterGlue (pretrained for XFeat keypoints) on the pairs' keypoints."""
    from ..learned.lighterglue import lighterglue

    lg = lighterglue()
    out = []
    for p in pairs:
        f0 = SimpleNamespace(keypoints=p.keypoints0, descriptors=p.descriptors0, image_size=p.image_size0)
        f1 = SimpleNamespace(keypoints=p.keypoints1, descriptors=p.descriptors1, image_size=p.image_size1)
        m, _ = lg.match_features(f0, f1)
        m0 = np.full(len(p.keypoints0), -1, np.int64)
        m0[m[:, 0]] = m[:, 1]
        out.append(m0)
    return out


def net_predictions(model, pairs) -> list[np.ndarray]:
    out = []
    for p in pairs:
        m, _ = model.match_arrays(
            p.keypoints0,
            p.scores0,
            p.descriptors0,
            p.image_size0,
            p.keypoints1,
            p.scores1,
            p.descriptors1,
            p.image_size1,
        )
        m0 = np.full(len(p.keypoints0), -1, np.int64)
        m0[m[:, 0]] = m[:, 1]
        out.append(m0)
    return out


def baselines(net: str, model_config: dict[str, Any], pairs, seed: int = 0) -> dict[str, dict[str, float]]:
    """Untrained network (same architecture, seeded init), mutual NN and, for points,
    LighterGlue on the same pairs."""
    import torch

    from ..learned.train import build_net

    gt = [p.matches0 for p in pairs]
    torch.manual_seed(seed)
    untrained = build_net(net, {"model": model_config}).eval()
    res = {
        "untrained": match_metrics(net_predictions(untrained, pairs), gt),
        "mnn": match_metrics(mnn_predictions(pairs), gt),
    }
    if net == "points":
        try:
            res["lighterglue"] = match_metrics(lighterglue_predictions(pairs), gt)
        except PlvoError as e:  # optional extra not installed
            log.warning("lighterglue baseline skipped: %s", e)
    return res


# ----------------------------------------------------------------------------- training


def plot_curve(record: dict[str, Any], path: str | Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = np.asarray(record["curve"], float).reshape(-1, 2)
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    ax[0].plot(c[:, 0], c[:, 1], lw=0.5, alpha=0.4, label="train loss (step)")
    if len(c) >= 20:
        k = max(5, len(c) // 40)
        ax[0].plot(c[k - 1 :, 0], np.convolve(c[:, 1], np.ones(k) / k, "valid"), label=f"train loss ({k}-step mean)")
    v = np.asarray(record.get("val_curve", []), float).reshape(-1, 4)
    if len(v):
        ax[0].plot(v[:, 0], v[:, 1], "o-", label="val loss (held-out worlds)")
        ax[1].plot(v[:, 0], v[:, 2], "o-", label="val precision")
        ax[1].plot(v[:, 0], v[:, 3], "s-", label="val recall")
    ax[0].set_xlabel("step")
    ax[0].set_ylabel("NLL")
    ax[0].legend()
    ax[0].grid(alpha=0.3)
    ax[1].set_xlabel("step")
    ax[1].set_ylim(0, 1)
    ax[1].legend()
    ax[1].grid(alpha=0.3)
    fig.suptitle(f"{record['net']} network ({NETS[record['net']]})")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


def _scenario_seeds(roots: list[str]) -> dict[str, int]:
    from ..learned.data import find_sequences

    seeds = {}
    for p in find_sequences(roots):
        man = p / "manifest.json"
        if man.is_file():
            seeds[p.parent.name] = json.loads(man.read_text())["seeds"]["scenario"]
    return seeds


def run_training(
    net: str,
    config: dict[str, Any],
    out_dir: str | Path,
    resume: bool = False,
    progress: bool = True,
    cache_dir: str | Path | None = None,
) -> dict[str, Any]:
    """Build (or read cached) pairs, train, validate on the held-out worlds, compare with
    baselines, write ``record.json`` + ``curve.png`` beside ``model.pt`` in ``out_dir``."""
    from ..learned.data import label_stats, load_pairs
    from ..learned.train import train_matcher

    if net not in NETS:
        raise TrainConfigError(f"--net: expected one of {sorted(NETS)}, got {net!r}")
    if not config["data_dirs"]:
        raise TrainConfigError(f"{config['source']}: no training data: give --data DIR or data_dirs")
    if not config["val_dirs"]:
        raise TrainConfigError(
            f"{config['source']}: no validation data: give --val DIR or val_dirs "
            "(held-out worlds, e.g. scenarios/val_*.toml rendered)"
        )
    overlap = set(map(lambda p: str(Path(p).resolve()), config["data_dirs"])) & set(
        map(lambda p: str(Path(p).resolve()), config["val_dirs"])
    )
    if overlap:
        raise TrainConfigError(f"validation folders {sorted(overlap)} are also training folders")
    t0 = time.perf_counter()
    train_pairs, train_seqs = load_pairs(config["data_dirs"], net, config["data"], cache_dir)
    val_pairs, val_seqs = load_pairs(config["val_dirs"], net, config["data"], cache_dir)
    train_seeds = _scenario_seeds(config["data_dirs"])
    val_seeds = _scenario_seeds(config["val_dirs"])
    shared = {k for k in train_seeds if k in val_seeds} | (set(train_seeds.values()) & set(val_seeds.values()))
    if shared:
        raise TrainConfigError(
            f"validation worlds share scenario names/seeds with training: {sorted(map(str, shared))}"
        )
    t_data = time.perf_counter() - t0
    log.info(
        "train-matcher %s: %d training pairs from %d sequences, %d validation pairs (%.0f s to load)",
        net,
        len(train_pairs),
        len(train_seqs),
        len(val_pairs),
        t_data,
    )
    from ..learned.data import data_config

    dcfg = data_config(config["data"])
    tcfg = {**config["train"]}
    if net == "lines":
        tcfg["lpoints"] = dcfg["lpoints"]  # inference must sample L-points like the training data
    t1 = time.perf_counter()
    rec = train_matcher(
        net,
        tcfg,
        train_pairs,
        out_dir,
        resume=resume,
        progress=progress,
        data_seeds={"train": train_seeds, "val": val_seeds},
        val_pairs=val_pairs,
    )
    t_train = time.perf_counter() - t1
    rec["val_baselines"] = baselines(net, rec["model_config"], val_pairs, seed=rec["config"]["seed"])
    rec.update(
        {
            "data_config": dcfg,
            "config_source": config["source"],
            "train_sequences": train_seqs,
            "val_sequences": val_seqs,
            "train_labels": label_stats(train_pairs),
            "val_labels": label_stats(val_pairs),
            "time_s": {
                "data": round(t_data, 1),
                "train_wall": round(t_train, 1),
                "train_steps": round(rec["elapsed_s"], 1),
            },
        }
    )
    out = Path(out_dir)
    write_json(out / "record.json", rec)
    plot_curve(rec, out / "curve.png")
    return rec


def install(out_dir: str | Path, net: str) -> list[Path]:
    """Copy a finished run's weights, record and curve into the package
    (``plvo_bench/learned/weights/<name>.{pt,record.json,curve.png}``)."""
    from ..learned.checkpoint import WEIGHTS_DIR

    out = Path(out_dir)
    name = NETS[net]
    rec = json.loads((out / "record.json").read_text())
    if rec.get("net") != net:
        raise TrainConfigError(f"{out / 'record.json'}: run is for net {rec.get('net')!r}, not {net!r}")
    WEIGHTS_DIR.mkdir(parents=True, exist_ok=True)
    dst = [WEIGHTS_DIR / f"{name}.pt", WEIGHTS_DIR / f"{name}.record.json", WEIGHTS_DIR / f"{name}.curve.png"]
    shutil.copyfile(out / "model.pt", dst[0])
    rec.pop("curve", None)  # per-step losses stay in the run folder; the package keeps the summary
    write_json(dst[1], rec)
    shutil.copyfile(out / "curve.png", dst[2])
    return dst


# ----------------------------------------------------------------------------- CLI


def _cmd(args: argparse.Namespace) -> int:
    import torch

    cfg = load_config(args.config)
    if args.data:
        cfg["data_dirs"] = list(args.data)
    if args.val:
        cfg["val_dirs"] = list(args.val)
    if args.steps is not None:
        cfg["train"]["steps"] = args.steps
    out = Path(args.out) if args.out else Path("out") / "train_matcher" / args.net
    if not args.resume and (out / "last.pt").exists():
        raise TrainConfigError(f"{out / 'last.pt'} exists: pass --resume to continue it, or another --out")
    threads = torch.get_num_threads()
    rec = run_training(args.net, cfg, out, resume=args.resume, progress=not args.no_progress, cache_dir=args.cache)
    torch.set_num_threads(threads)
    v = rec["val"]
    print(
        f"{args.net}: val precision {v['precision']:.3f} recall {v['recall']:.3f} "
        f"({rec['val_labels']['pairs']} held-out pairs); weights {out / 'model.pt'}"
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
        "(pairs labelled from depth + poses), validate on held-out worlds.",
    )
    p.add_argument("--net", required=True, choices=sorted(NETS))
    p.add_argument(
        "--config",
        default="cpu",
        help="built-in 'cpu' (default, ~10-15 min per net on 2 cores) or 'gpu', or a .toml/.json file",
    )
    p.add_argument("--data", nargs="+", metavar="DIR", help="training dataset roots (default: the config's data_dirs)")
    p.add_argument("--val", nargs="+", metavar="DIR", help="held-out validation roots (default: the config's val_dirs)")
    p.add_argument("--out", help="run folder (default: out/train_matcher/NET)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    p.add_argument("--steps", type=int, help="override train.steps (e.g. to extend a run with --resume)")
    p.add_argument("--cache", help="feature/label cache folder (default: ROOT/.learned_cache per dataset root)")
    p.add_argument("--install", action="store_true", help="copy the weights into plvo_bench/learned/weights/")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cmd)
