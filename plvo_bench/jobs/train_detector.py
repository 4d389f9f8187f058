"""``plvo-bench train-detector``: train the learned line detector (``sold2-lite``) on
rendered drives, validate on held-out worlds, keep the best validation step.

A config (TOML or JSON, or the built-in name ``cpu``) has the sections of
:data:`plvo_bench.learned.train_detector.DEFAULT_CONF` (``[train]``, ``[model]``,
``[labels]``, ``[augment]``, ``[data]``) and the dataset roots ``data_dirs`` /
``val_dirs``; every key is checked (unknown keys, types, both ends of every number).
Training and validation sequences also come from suites in the dataset cache
(``--suite`` / ``--val-suite``, as for ``train-matcher``), and must share no sequence,
world name or world seed. The run folder gets ``model.pt`` (the selected weights, with
the seeds of the worlds that trained and validated them), ``last.pt`` / ``best.pt``
(resumable), ``record.json`` and ``curve.png``; the record also holds LSD's numbers on
the same validation images.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import atomic_path, write_json
from ..dataset.identity import sequence_identity
from ..errors import ConfigError
from ..eval.line_detection import DetectionCounts, score_image
from ..features import LINE_DETECTORS
from ..jobs.train_matcher import TrainConfigError, check_disjoint, read_config_file
from ..learned.detector_data import DetectorData
from ..paths import project_out, project_path
from ..provenance import write_result

# The torch modules of plvo_bench.learned are imported inside the functions that use them
# (~1 s), since the CLI imports this module for every command's --help.

CONFIG_DIR = Path(__file__).resolve().parents[1] / "learned" / "configs"
BUILTIN_CONFIGS = {"cpu": CONFIG_DIR / "detector_cpu.toml"}
SECTIONS = ("train", "model", "labels", "augment", "data")
TOP_KEYS = {*SECTIONS, "data_dirs", "val_dirs"}
DEFAULT_OUT = project_out("train_detector")  # the project's out/, not the cwd's (plvo_bench.paths.project_root)
INSTALL_NAME = "line_detector"


def load_config(source: str | Path | dict | None = "cpu") -> dict[str, Any]:
    """Read and validate a detector training config -> {sections..., data_dirs, val_dirs,
    source}. Raises :class:`TrainConfigError` naming the file and the key."""
    from ..learned.train_detector import detector_config

    raw, file = read_config_file(source, BUILTIN_CONFIGS, TOP_KEYS)
    try:
        cfg = detector_config({k: raw[k] for k in SECTIONS if k in raw})
    except ConfigError as e:
        raise TrainConfigError(f"{file}: {e}") from None
    dirs = {}
    for k in ("data_dirs", "val_dirs"):
        v = raw.get(k, [])
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
            raise TrainConfigError(f"{file}: key '{k}': expected a list of folder paths, got {v!r}")
        dirs[k] = v
    return {**cfg, **dirs, "source": file}


# ----------------------------------------------------------------------------- metrics


def detection_score(preds: list[np.ndarray], data: DetectorData) -> dict[str, float]:
    """Segment and length precision / recall of ``preds`` (one array per item of ``data``,
    a :class:`DetectorData`) against the exact GT, by
    :mod:`plvo_bench.eval.line_detection`'s rule."""
    total = DetectionCounts()
    for k, segs in enumerate(preds):
        gt, vis = data.gt(k)
        total.add(score_image(segs, gt, vis))
    d = total.as_dict()
    keys = ("precision", "recall", "f1", "length_precision", "length_recall", "length_f1", "recall_visible")
    return {k: d[k] for k in keys} | {"detections_per_image": d["detections_per_image"]}


def lsd_baseline(val: DetectorData) -> dict[str, float]:
    """LSD (the VO methods' detector, default config) on the validation images."""
    lsd = LINE_DETECTORS.create("lsd")
    return detection_score([lsd(val.image(k)).segments for k in range(len(val))], val)


# ----------------------------------------------------------------------------- training


def plot_curve(record: dict[str, Any], path: str | Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = np.asarray(record["curve"], float).reshape(-1, 4)
    v = record.get("val_curve") or []
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    ax[0].plot(c[:, 0], c[:, 1], lw=0.5, alpha=0.4, label="train loss (step)")
    if len(c) >= 20:
        k = max(5, len(c) // 40)
        ax[0].plot(c[k - 1 :, 0], np.convolve(c[:, 1], np.ones(k) / k, "valid"), label=f"train loss ({k}-step mean)")
    steps = [p["step"] for p in v]
    if v:
        ax[0].plot(steps, [p["loss"] for p in v], "o-", label="val loss (held-out worlds)")
        for key, mark in (("precision", "o-"), ("recall", "s-"), ("f1", "^-"), ("length_f1", "x--")):
            if all(p.get(key) is not None for p in v):
                ax[1].plot(steps, [p[key] for p in v], mark, label=f"val {key}")
    for name, b in (record.get("val_baselines") or {}).items():
        ax[1].axhline(b["f1"] or 0.0, color="grey", ls=":", label=f"{name} val f1")
    ax[0].set_xlabel("step")
    ax[0].set_ylabel("loss")
    ax[0].legend(fontsize=8)
    ax[0].grid(alpha=0.3)
    ax[1].set_xlabel("step")
    ax[1].set_ylim(0, 1)
    ax[1].legend(fontsize=8)
    ax[1].grid(alpha=0.3)
    fig.suptitle("line detector (sold2-lite): loss and held-out detection scores")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
    return Path(path)


def _describe(sources) -> list[dict[str, Any]]:
    """Each source by what it is (name, condition, seed, content identity), not where it lay:
    the record is installed beside the weights and read on other machines."""
    return [
        {"name": s.name, "condition": s.condition, "seed": s.seed, "identity": sequence_identity(s.path)}
        for s in sources
    ]


def run_training(
    config: dict[str, Any],
    out_dir: str | Path,
    *,
    resume: bool = False,
    progress: bool = True,
    train_sources: list | None = None,
    val_sources: list | None = None,
) -> dict[str, Any]:
    """Load the data, refuse shared worlds, train, and write ``record.json`` + ``curve.png``
    beside ``model.pt`` in ``out_dir``. Training sequences: ``config['data_dirs']`` plus
    ``train_sources``; validation: ``config['val_dirs']`` plus ``val_sources``."""
    from ..learned.data import as_sources
    from ..learned.train_detector import train_detector

    if not config["data_dirs"] and not train_sources:
        raise TrainConfigError(f"{config['source']}: no training data: give --data DIR, --suite SUITE or data_dirs")
    if not config["val_dirs"] and not val_sources:
        raise TrainConfigError(
            f"{config['source']}: no validation data: give --val DIR, --val-suite SUITE or val_dirs (held-out worlds)"
        )
    train_src = as_sources(list(config["data_dirs"]) + list(train_sources or []))
    val_src = as_sources(list(config["val_dirs"]) + list(val_sources or []))
    check_disjoint(train_src, val_src)  # before any image is read
    d = config["data"]
    train = DetectorData([s.path for s in train_src], d["stride"], d["cameras"], config["labels"])
    val = DetectorData([s.path for s in val_src], d["val_stride"], d["val_cameras"], config["labels"])
    seeds = {
        part: {s.name: s.seed for s in src if s.seed is not None}
        for part, src in (("train", train_src), ("val", val_src))
    }
    t0 = time.perf_counter()
    sections = {k: config[k] for k in ("train", "model", "labels", "augment", "data")}
    rec = train_detector(
        sections, train, val, out_dir, score=detection_score, resume=resume, progress=progress, data_seeds=seeds
    )
    rec["val_baselines"] = {"lsd": lsd_baseline(val)}
    rec.update(
        {
            "config_source": project_path(config["source"]),  # checkout-relative: read on other machines
            "data_sources": {"train": _describe(train_src), "val": _describe(val_src)},
            "time_s": {"train_wall": round(time.perf_counter() - t0, 1), "train_steps": rec["elapsed_s"]},
        }
    )
    out = Path(out_dir)
    write_result(out / "record.json", rec, finite=True)
    plot_curve(rec, out / "curve.png")
    return rec


def install(out_dir: str | Path) -> list[Path]:
    """Copy a finished run's weights, record and curve into the package
    (``plvo_bench/learned/weights/line_detector.{pt,record.json,curve.png}``), where the
    detector's ``weights = "shipped"`` finds them."""
    from ..learned.checkpoint import WEIGHTS_DIR

    out = Path(out_dir)
    rec = json.loads((out / "record.json").read_text())
    if rec.get("kind") != INSTALL_NAME:
        raise TrainConfigError(f"{out / 'record.json'}: not a line-detector run (kind {rec.get('kind')!r})")
    dst = [WEIGHTS_DIR / f"{INSTALL_NAME}{s}" for s in (".pt", ".record.json", ".curve.png")]
    with atomic_path(dst[0]) as tmp:
        shutil.copyfile(out / "model.pt", tmp)
    rec.pop("curve", None)  # per-step losses stay in the run folder; the package keeps the summary
    write_json(dst[1], rec, finite=True)
    with atomic_path(dst[2]) as tmp:
        shutil.copyfile(out / "curve.png", tmp)
    return dst


# ----------------------------------------------------------------------------- CLI


def _fmt(v: dict[str, Any]) -> str:
    f = lambda x: "-" if x is None else f"{x:.3f}"  # noqa: E731
    return (
        f"precision {f(v.get('precision'))} recall {f(v.get('recall'))} f1 {f(v.get('f1'))}, "
        f"length precision {f(v.get('length_precision'))} recall {f(v.get('length_recall'))}"
    )
