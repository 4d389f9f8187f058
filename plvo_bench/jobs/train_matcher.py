"""``plvo-bench train-matcher``: train the P-point or L-point network on rendered drives.

Library functions first (:func:`load_config`, :func:`run_training`, :func:`baselines`,
:func:`install`), a thin CLI on top. A config (TOML or JSON, or the built-in names
``cpu`` / ``gpu`` / ``cpu-scale`` / ``gpu-scale``) has the sections ``[train]``
(:data:`~plvo_bench.learned.train.DEFAULT_CONF`, with ``[[train.stages]]`` for a staged
schedule), ``[data]`` (:data:`~plvo_bench.learned.data.DEFAULT_CONF`: the rendered 3D-GT
pairs and the features of every pair) and ``[homography]``
(:data:`~plvo_bench.learned.homography_data.DEFAULT_CONF`: warped rendered frames, the
``homography`` source of a stage), and the dataset roots ``data_dirs`` / ``val_dirs``.
Training and validation sequences also come from suites in the dataset cache
(``--suite`` / ``--val-suite``). Validation numbers come from the held-out worlds only
(seeds never used for training: refused otherwise).
"""

from __future__ import annotations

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
from ..dataset.identity import sequence_identity
from ..errors import ConfigError, PlvoError
from ..paths import project_path
from ..provenance import write_result
from ..registry import merge_config
from ..suites.cache import plan, suite_sequences
from ..suites.spec import load_suite

# plvo_bench.learned.* and torch are imported inside the functions that use them: they
# import torch (~1 s), and the CLI imports this module for every command's --help.

log = logging.getLogger(__name__)

CONFIG_DIR = Path(__file__).resolve().parents[1] / "learned" / "configs"
BUILTIN_CONFIGS = {
    "cpu": CONFIG_DIR / "train_cpu.toml",
    "gpu": CONFIG_DIR / "train_gpu.toml",
    "cpu-scale": CONFIG_DIR / "train_cpu_scale.toml",
    "cpu-session": CONFIG_DIR / "train_cpu_session.toml",
    "gpu-scale": CONFIG_DIR / "train_gpu_scale.toml",
}
# --net -> the package weights' file name. 'lines-lg' fine-tunes the pretrained LighterGlue
# on L-point pairs (the L-point rows' pretrained start, issue 13 item 2).
NETS = {"points": "point_gnn", "lines": "line_gnn", "lines-lg": "lpoint_lighterglue"}
TOP_KEYS = {"train", "data", "homography", "data_dirs", "val_dirs"}
SOURCES = ("rendered", "homography")  # data sources a stage may read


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


def read_config_file(
    source: str | Path | dict | None, builtins: dict[str, Path], top_keys: set[str]
) -> tuple[dict[str, Any], str]:
    """(top-level table, file name for messages) of a training config: a built-in name (None
    = ``cpu``), a ``.toml`` / ``.json`` path or a dict; a missing or unparsable file or an
    unknown top-level key raises :class:`TrainConfigError` naming the file."""
    if source is None:
        source = "cpu"
    if isinstance(source, dict):
        raw, file = dict(source), "<config>"
    else:
        path = builtins.get(str(source), Path(source))
        file = str(path)
        if not path.is_file():
            raise TrainConfigError(
                f"{file}: config not found (expected a .toml/.json file or one of {sorted(builtins)})"
            )
        text = path.read_text()
        try:
            raw = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
        except (json.JSONDecodeError, tomllib.TOMLDecodeError) as e:
            raise TrainConfigError(f"{file}: not valid {'JSON' if path.suffix == '.json' else 'TOML'}: {e}") from None
    unknown = set(raw) - top_keys
    if unknown:
        raise TrainConfigError(f"{file}: unknown key(s) {sorted(unknown)}; expected some of {sorted(top_keys)}")
    return raw, file


def load_config(source: str | Path | dict | None = "cpu") -> dict[str, Any]:
    """Read and validate a training config -> {train, data, data_dirs, val_dirs, source}.

    ``source``: ``cpu`` / ``gpu`` (built-in), a ``.toml`` / ``.json`` path, a dict, or
    None (= ``cpu``). Unknown keys and wrong types raise :class:`TrainConfigError` naming
    the file and the key."""
    from ..learned import data as learned_data
    from ..learned import train as learned_train

    raw, file = read_config_file(source, BUILTIN_CONFIGS, TOP_KEYS)
    from ..learned import homography_data

    train = _check_section(raw.get("train", {}), learned_train.DEFAULT_CONF, learned_train.CONF_RANGES, file, "train")
    data = _check_section(raw.get("data", {}), learned_data.DEFAULT_CONF, learned_data.CONF_RANGES, file, "data")
    homography = _check_section(
        raw.get("homography", {}), homography_data.DEFAULT_CONF, homography_data.CONF_RANGES, file, "homography"
    )
    merged = merge_config("training config", learned_train.DEFAULT_CONF, train)  # checked just above
    if merged["select"] not in learned_train.SELECT:
        raise TrainConfigError(
            f"{file}: key 'train.select': expected one of {list(learned_train.SELECT)}, got {merged['select']!r}"
        )
    try:
        plan = learned_train.stage_plan(merged, _prefix="train.")
        learned_data.data_config(data)
        homography_data.homography_config(homography)
    except ConfigError as e:
        raise TrainConfigError(f"{file}: {e}") from None
    for i, st in enumerate(plan if train.get("stages") else []):
        if st["source"] not in SOURCES:
            raise TrainConfigError(
                f"{file}: key 'train.stages[{i}].source': expected one of {list(SOURCES)}, got {st['source']!r}"
            )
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
    return {"train": train, "data": data, "homography": homography, **dirs, "source": file}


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


def baselines(
    net: str, model_config: dict[str, Any], pairs, seed: int = 0, lpoints: dict[str, Any] | None = None
) -> dict[str, dict[str, float]]:
    """Untrained network (same architecture, seeded init), mutual NN and, for points,
    LighterGlue on the same pairs. ``lpoints``: the lines network's L-point config, which
    decides its input width (line-aware descriptors)."""
    import torch

    from ..learned.train import build_net

    gt = [p.matches0 for p in pairs]
    torch.manual_seed(seed)
    untrained = build_net(net, {"model": model_config, "lpoints": lpoints}).eval()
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


def _seeds(sources) -> dict[str, int]:
    """{world name: world (scenario) seed} of sequence sources (one entry per world)."""
    return {s.name: s.seed for s in sources if s.seed is not None}


def suite_sources(suite_path: str | Path, cache: str | Path, split: str) -> tuple[list, Any]:
    """The complete sequences of a suite's ``split`` in the dataset cache, named and seeded
    by the suite (cache folders are all called ``seq``), and the loaded suite."""
    from ..learned.data import SequenceSource

    paths = suite_sequences(suite_path, cache, split)  # every one complete, or one clear error
    suite = load_suite(suite_path)
    planned = [p for p in plan(suite, cache) if p.seq.split == split]
    out = [
        SequenceSource(Path(p.entry.sequence_dir), p.seq.name, p.seq.scenario.meta.seed, f"suite {suite.name} {split}")
        for p in planned
    ]
    assert [s.path for s in out] == [Path(p) for p in paths]
    return out, suite


def check_disjoint(train_sources, val_sources) -> None:
    """Training and validation share no sequence folder, world name or world seed."""
    tp, vp = {str(s.path.resolve()) for s in train_sources}, {str(s.path.resolve()) for s in val_sources}
    if tp & vp:
        raise TrainConfigError(f"validation and training share sequences {sorted(tp & vp)[:3]}")
    ts, vs = _seeds(train_sources), _seeds(val_sources)
    shared = {k for k in ts if k in vs} | (set(ts.values()) & set(vs.values()))
    if shared:
        raise TrainConfigError(
            f"validation worlds share scenario names/seeds with training: {sorted(map(str, shared))}"
        )


def _describe(sources) -> list[dict[str, Any]]:
    return [  # what each source is, never where it lay (the record is installed beside the weights)
        {
            "name": s.name,
            "condition": s.condition,
            "seed": s.seed,
            "origin": s.origin,
            "identity": sequence_identity(s.path),
        }
        for s in sources
    ]


def run_training(
    net: str,
    config: dict[str, Any],
    out_dir: str | Path,
    resume: bool = False,
    progress: bool = True,
    cache_dir: str | Path | None = None,
    train_sources: list | None = None,
    val_sources: list | None = None,
    data_only: bool = False,
) -> dict[str, Any]:
    """Build (or read cached) pairs, train, validate on the held-out worlds, compare with
    baselines, write ``record.json`` + ``curve.png`` beside ``model.pt`` in ``out_dir``.

    Training sequences: ``config['data_dirs']`` plus ``train_sources``
    (:class:`~plvo_bench.learned.data.SequenceSource`, e.g. :func:`suite_sources`);
    validation: ``config['val_dirs']`` plus ``val_sources``. Every stage of the schedule
    reads its source from the training sequences: ``rendered`` = pairs labelled from depth
    + poses, ``homography`` = their frames warped. Validation is always on rendered 3D-GT
    pairs of the held-out worlds. ``data_only``: build the caches and return the counts."""
    from ..learned.data import as_sources, data_config, label_stats, load_pairs
    from ..learned.homography_data import homography_config, load_homography_pairs
    from ..learned.lpoints import descriptor_dim
    from ..learned.train import NET_KINDS, sources_needed, train_config, train_matcher

    if net not in NETS:
        raise TrainConfigError(f"--net: expected one of {sorted(NETS)}, got {net!r}")
    if not config["data_dirs"] and not train_sources:
        raise TrainConfigError(f"{config['source']}: no training data: give --data DIR, --suite SUITE or data_dirs")
    if not config["val_dirs"] and not val_sources:
        raise TrainConfigError(
            f"{config['source']}: no validation data: give --val DIR, --val-suite SUITE or val_dirs "
            "(held-out worlds, e.g. scenarios/val_*.toml rendered)"
        )
    overlap = set(map(lambda p: str(Path(p).resolve()), config["data_dirs"])) & set(
        map(lambda p: str(Path(p).resolve()), config["val_dirs"])
    )
    if overlap:
        raise TrainConfigError(f"validation folders {sorted(overlap)} are also training folders")
    t0 = time.perf_counter()
    train_src = as_sources(list(config["data_dirs"]) + list(train_sources or []))
    val_src = as_sources(list(config["val_dirs"]) + list(val_sources or []))
    if not train_src:
        raise TrainConfigError(f"no rendered sequences found under the training folders {config['data_dirs']}")
    if not val_src:
        raise TrainConfigError(f"no rendered sequences found under the validation folders {config['val_dirs']}")
    check_disjoint(train_src, val_src)  # before any feature is computed
    dcfg = data_config(config["data"])
    hcfg = homography_config(config.get("homography"))
    tcfg = {**config["train"]}
    kind = NET_KINDS[net]  # the pairs the net learns from: points or L-points
    if kind == "lines":
        tcfg["lpoints"] = dcfg["lpoints"]  # inference must sample L-points like the training data
    if net == "lines-lg" and descriptor_dim(64, dcfg["lpoints"]) != 64:
        raise TrainConfigError(
            f"{config['source']}: key 'data.lpoints': --net lines-lg takes plain XFeat descriptors; "
            "line-aware L-points (side_offset_px > 0, line_geometry) are for --net lines"
        )
    needed = sources_needed(train_config(tcfg))
    train_sets: dict[str, Any] = {}
    train_seqs: list[str] = []
    for source in needed:
        if source == "homography":
            train_sets[source], names = load_homography_pairs(train_src, kind, dcfg, hcfg, cache_dir)
        else:
            train_sets[source], names = load_pairs(train_src, kind, dcfg, cache_dir)
        train_seqs = train_seqs or names
    val_pairs, val_seqs = load_pairs(val_src, kind, dcfg, cache_dir)
    train_seeds, val_seeds = _seeds(train_src), _seeds(val_src)
    t_data = time.perf_counter() - t0
    log.info(
        "train-matcher %s: %s training pairs from %d sequences, %d validation pairs (%.0f s to load)",
        net,
        ", ".join(f"{len(v)} {k}" for k, v in train_sets.items()),
        len(train_seqs),
        len(val_pairs),
        t_data,
    )
    train_labels = {k: label_stats(v) for k, v in train_sets.items()}
    summary: dict[str, Any] = {
        "train_labels": train_labels,
        "val_labels": label_stats(val_pairs),
        "train_sequences": train_seqs,
        "val_sequences": val_seqs,
        "time_s": {"data": round(t_data, 1)},
    }
    if data_only:
        return summary
    t1 = time.perf_counter()
    rec = train_matcher(
        net,
        tcfg,
        train_sets if config["train"].get("stages") else train_sets[needed[0]],
        out_dir,
        resume=resume,
        progress=progress,
        data_seeds={"train": train_seeds, "val": val_seeds},
        val_pairs=val_pairs,
    )
    t_train = time.perf_counter() - t1
    rec["val_baselines"] = baselines(
        net, rec["model_config"], val_pairs, seed=rec["config"]["seed"], lpoints=rec["config"].get("lpoints")
    )
    rec.update(
        {
            "data_config": dcfg,
            "homography_config": hcfg if "homography" in train_sets else None,
            "config_source": project_path(config["source"]),  # checkout-relative: read on other machines
            "train_sequences": train_seqs,
            "val_sequences": val_seqs,
            "data_sources": {"train": _describe(train_src), "val": _describe(val_src)},
            # the rendered 3D-GT labels under the old key, every source's beside them
            "train_labels": train_labels.get("rendered") or next(iter(train_labels.values())),
            "train_labels_by_source": train_labels,
            "val_labels": summary["val_labels"],
            "time_s": {
                "data": round(t_data, 1),
                "train_wall": round(t_train, 1),
                "train_steps": round(rec["elapsed_s"], 1),
            },
        }
    )
    out = Path(out_dir)
    write_result(out / "record.json", rec)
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
