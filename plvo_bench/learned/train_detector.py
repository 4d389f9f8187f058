"""Training loop of the learned line detector (:mod:`plvo_bench.learned.line_detector`).

Each step draws ``batch_size`` random crops of the training images
(:class:`~plvo_bench.learned.detector_data.DetectorData`, labels from the exact GT) and
minimises ``junction_weight`` x the 65-class cross-entropy of the junction cells plus
``heatmap_weight`` x the binary cross-entropy of the line heatmap, whose line pixels
weigh ``heatmap_pos_weight`` (lines cover a few percent of the pixels: unweighted, the
cheap answer "no line anywhere" dominates the loss).

Every ``val_every`` steps (and at the last) the network is scored on the whole images of
the held-out worlds: mean loss and, through the caller's ``score`` function, detection
precision / recall of the extracted segments. ``select`` (``f1`` default,
``length_f1``, ``loss`` or ``last``) keeps the best weights in ``best.pt`` and writes
them as ``model.pt``. Checkpoints (``last.pt``, every ``checkpoint_every`` steps) hold
model, optimiser, step, curves, the best point so far and both RNG states, so a killed
run resumes exactly (all writes atomic).
"""

from __future__ import annotations

import copy
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from ..atomic import atomic_path
from ..errors import ConfigError
from ..provenance import write_result
from ..registry import merge_config, prefixed
from . import detector_data, line_detector
from .checkpoint import load_torch_file
from .detector_data import DetectorData, Sample
from .line_detector import HeatmapLineNet, detect_lines

log = logging.getLogger(__name__)

TRAIN_DEFAULT: dict[str, Any] = {
    "seed": 0,
    "steps": 3000,
    "lr": 1e-3,
    "batch_size": 8,
    "crop": [256, 256],  # h, w; multiples of 8
    "junction_weight": 1.0,
    "heatmap_weight": 1.0,
    "heatmap_pos_weight": 4.0,
    "grad_clip": 5.0,
    "checkpoint_every": 100,
    "val_every": 250,  # 0: validate at the last step only
    "val_max_images": 16,  # evenly spread over the validation images: comparable curve points
    "num_threads": 0,  # torch intra-op threads while training (0: leave as is)
    "device": "cpu",  # cpu | cuda | auto
    "select": "f1",
}
TRAIN_RANGES: dict[str, tuple[float, float]] = {
    "seed": (0, 2**63 - 1),
    "steps": (1, 10_000_000),
    "lr": (1e-8, 1.0),
    "batch_size": (1, 1024),
    "crop": (8, 8192),
    "junction_weight": (0.0, 1000.0),
    "heatmap_weight": (0.0, 1000.0),
    "heatmap_pos_weight": (0.01, 1000.0),
    "grad_clip": (0.0, 1e6),
    "checkpoint_every": (1, 10_000_000),
    "val_every": (0, 10_000_000),
    "val_max_images": (1, 100_000),
    "num_threads": (0, 1024),
}
DATA_DEFAULT: dict[str, Any] = {"stride": 1, "cameras": ["left", "right"], "val_stride": 4, "val_cameras": ["left"]}
DATA_RANGES: dict[str, tuple[float, float]] = {"stride": (1, 100_000), "val_stride": (1, 100_000)}
# The whole config of a run: the sections of a detector TOML file (harness/train_detector.py).
DEFAULT_CONF: dict[str, Any] = {
    "train": TRAIN_DEFAULT,
    "model": line_detector.DEFAULT_CONF,
    "labels": detector_data.LABELS_DEFAULT,
    "augment": detector_data.AUGMENT_DEFAULT,
    "data": DATA_DEFAULT,
}
CONF_RANGES: dict[str, tuple[float, float]] = {
    **prefixed("train", TRAIN_RANGES),
    **prefixed("model", line_detector.CONF_RANGES),
    **prefixed("labels", detector_data.LABELS_RANGES),
    **prefixed("augment", detector_data.AUGMENT_RANGES),
    **prefixed("data", DATA_RANGES),
}
SELECT = ("f1", "length_f1", "loss", "last")
Score = Callable[[list[np.ndarray], DetectorData], dict[str, float]]  # predictions -> metrics


def detector_config(config: dict[str, Any] | None) -> dict[str, Any]:
    """The merged, checked config (unknown keys, types and ranges; one line naming the key)."""
    cfg = merge_config("train_detector", DEFAULT_CONF, config, ranges=CONF_RANGES)
    t = cfg["train"]
    if t["select"] not in SELECT:
        raise ConfigError(
            f"train_detector: config key 'train.select': expected one of {list(SELECT)}, got {t['select']!r}"
        )
    if len(t["crop"]) != 2 or any(int(c) % detector_data.CELL for c in t["crop"]):
        raise ConfigError(
            f"train_detector: config key 'train.crop': expected [h, w], multiples of 8, got {t['crop']!r}"
        )
    line_detector.model_config(cfg["model"])
    detector_data.augment_config(cfg["augment"], "train_detector: augment")
    return cfg


def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name not in ("cpu", "cuda"):
        raise ConfigError(f"train_detector: config key 'train.device': expected cpu, cuda or auto, got {name!r}")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("train_detector: config key 'train.device' is 'cuda' but torch sees no CUDA device")
    return torch.device(name)


def _save(path: Path, obj: dict[str, Any]) -> None:
    with atomic_path(path) as tmp:
        torch.save(obj, tmp)


def batch_tensors(samples: list[Sample], dev: torch.device) -> dict[str, torch.Tensor]:
    return {
        "image": torch.from_numpy(np.stack([s.image for s in samples]))[:, None].to(dev),
        "junctions": torch.from_numpy(np.stack([s.junctions for s in samples])).to(dev),
        "heatmap": torch.from_numpy(np.stack([s.heatmap for s in samples]))[:, None].to(dev),
    }


def losses(net: HeatmapLineNet, batch: dict[str, torch.Tensor], t: dict[str, Any]) -> dict[str, torch.Tensor]:
    out = net(batch["image"])
    junc = F.cross_entropy(out["junction_logits"], batch["junctions"])
    pos = torch.tensor(t["heatmap_pos_weight"], device=batch["image"].device)
    heat = F.binary_cross_entropy_with_logits(out["heatmap_logits"], batch["heatmap"], pos_weight=pos)
    return {"total": t["junction_weight"] * junc + t["heatmap_weight"] * heat, "junction": junc, "heatmap": heat}


def _resumable(cfg: dict[str, Any]) -> dict[str, Any]:
    """What a resumed run must share with its checkpoint: all but length, threads, device."""
    t = {k: v for k, v in cfg["train"].items() if k not in ("steps", "num_threads", "device")}
    return {**cfg, "train": t}


def _score(v: dict[str, float], select: str) -> float:
    if select == "loss":
        return -v["loss"]
    return float(v.get(select) or 0.0)


def validate(net: HeatmapLineNet, val: DetectorData, idx: list[int], t: dict[str, Any], score: Score | None):
    """Mean loss on the whole images ``idx`` of ``val`` and the caller's detection metrics."""
    net.eval()
    dev = next(net.parameters()).device
    total, preds = [], []
    with torch.inference_mode():
        for k in idx:
            total.append(float(losses(net, batch_tensors([val.full(k)], dev), t)["total"]))
    for k in idx:
        preds.append(detect_lines(net, val.image(k)))
    net.train()
    out = {"loss": float(np.mean(total)) if total else float("nan")}
    if score is not None:
        sub = copy.copy(val)
        sub.items = [val.items[k] for k in idx]
        out.update(score(preds, sub))
    return out


def _spread(n: int, k: int) -> list[int]:
    return [int(i) for i in np.linspace(0, n - 1, k).astype(int)] if n > k else list(range(n))


def train_detector(
    config: dict[str, Any] | None,
    train: DetectorData,
    val: DetectorData,
    out_dir: str | Path,
    *,
    score: Score | None = None,
    resume: bool = False,
    progress: bool = True,
    data_seeds: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Train, validate, select; returns the record also written to ``out_dir/record.json``
    (selected weights: ``out_dir/model.pt``)."""
    cfg = detector_config(config)
    threads = torch.get_num_threads()
    if cfg["train"]["num_threads"]:
        torch.set_num_threads(int(cfg["train"]["num_threads"]))
    try:
        return _train(cfg, train, val, Path(out_dir), score, resume, progress, data_seeds or {})
    finally:
        torch.set_num_threads(threads)


def _train(cfg, train: DetectorData, val: DetectorData, out: Path, score, resume, progress, seeds) -> dict[str, Any]:
    t = cfg["train"]
    if not len(train) or not len(val):
        raise ConfigError(f"train_detector: {len(train)} training and {len(val)} validation images; both must be > 0")
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(t["seed"])
    rng = np.random.default_rng(t["seed"])
    dev = _device(t["device"])
    net = HeatmapLineNet(cfg["model"]).to(dev)
    opt = torch.optim.Adam(net.parameters(), lr=t["lr"])
    state: dict[str, Any] = {
        "step": 0,
        "curve": [],
        "val_curve": [],
        "elapsed_s": 0.0,
        "best": None,
        "best_model": None,
    }
    ckpt = out / "last.pt"
    if resume and ckpt.exists():
        st = load_torch_file(ckpt)  # weights_only: a checkpoint cannot run code
        if st.get("kind") != "line_detector_train" or _resumable(st["config"]) != _resumable(cfg):
            raise ConfigError(f"{ckpt}: checkpoint of another config; use a new out_dir or train without resume")
        net.load_state_dict(st["model"])
        opt.load_state_dict(st["optim"])
        state = {k: st[k] for k in state}
        rng.bit_generator.state = st["np_rng"]
        torch.set_rng_state(st["torch_rng"])
    val_idx = _spread(len(val), t["val_max_images"])
    crop = (int(t["crop"][0]), int(t["crop"][1]))
    aug = detector_data.augment_config(cfg["augment"])

    def run_validation() -> None:
        v = validate(net, val, val_idx, t, score)
        state["val_curve"].append({"step": state["step"], **v})
        if t["select"] == "last":
            return
        sc = _score(v, t["select"])
        if state["best"] is None or sc > state["best"]["score"]:  # ties keep the earlier step
            state["best"] = {"step": state["step"], "select": t["select"], "score": sc, **v}
            state["best_model"] = {k: x.detach().cpu().clone() for k, x in net.state_dict().items()}
            _save(out / "best.pt", {"kind": "line_detector_best", "step": state["step"], "model": state["best_model"]})

    bar = tqdm(total=t["steps"], initial=state["step"], desc="train-detector", disable=not progress)
    net.train()
    run_times = []
    while state["step"] < t["steps"]:
        t0 = time.perf_counter()
        ks = rng.integers(0, len(train), t["batch_size"])
        batch = batch_tensors([train.sample(int(k), crop, aug, rng) for k in ks], dev)
        opt.zero_grad()
        loss = losses(net, batch, t)
        loss["total"].backward()
        if t["grad_clip"]:
            torch.nn.utils.clip_grad_norm_(net.parameters(), t["grad_clip"])
        opt.step()
        state["step"] += 1
        dt = time.perf_counter() - t0
        state["elapsed_s"] += dt
        run_times.append(dt)
        values = [round(float(loss[k].detach()), 5) for k in ("total", "junction", "heatmap")]
        state["curve"].append([state["step"], *values])
        bar.update(1)
        bar.set_postfix(loss=f"{values[0]:.3f}")
        step = state["step"]
        if (t["val_every"] and step % t["val_every"] == 0) or step == t["steps"]:
            run_validation()
        if step % t["checkpoint_every"] == 0 or step == t["steps"]:
            _save(ckpt, _checkpoint(cfg, net, opt, state, rng))
    bar.close()
    if not state["val_curve"] or state["val_curve"][-1]["step"] != state["step"]:
        run_validation()  # a resumed run that was already complete
    return _finish(cfg, net, val, out, score, state, seeds, run_times, train)


def _checkpoint(cfg, net, opt, state, rng) -> dict[str, Any]:
    return {
        "kind": "line_detector_train",
        "config": cfg,
        "model": net.state_dict(),
        "optim": opt.state_dict(),
        **state,
        "np_rng": copy.deepcopy(rng.bit_generator.state),
        "torch_rng": torch.get_rng_state(),
    }


def _finish(cfg, net, val, out: Path, score, state, seeds, run_times, train) -> dict[str, Any]:
    t = cfg["train"]
    every = list(range(len(val)))
    val_last = validate(net, val, every, t, score)
    best = state["best"]
    if best is not None and state["best_model"] is not None and best["step"] != state["step"]:
        net.load_state_dict(state["best_model"])  # the selected weights become model.pt
        val_sel = validate(net, val, every, t, score)
    else:
        val_sel = val_last
    _save(
        out / "model.pt",
        {
            "kind": line_detector.KIND,
            "model": {k: v.cpu() for k, v in net.state_dict().items()},
            "model_config": net.conf,
            "data_seeds": seeds,
            "step": best["step"] if best else state["step"],
        },
    )
    rec = {
        "kind": line_detector.KIND,
        "config": cfg,
        "model_config": net.conf,
        "parameters": int(sum(p.numel() for p in net.parameters())),
        "data": {"train_images": len(train), "val_images": len(val), "seeds": seeds},
        "step": state["step"],
        "curve": state["curve"],
        "val_curve": state["val_curve"],
        "selected": best,
        "val": val_sel,
        "val_last": val_last,
        "elapsed_s": round(state["elapsed_s"], 1),
        "step_s_this_run": round(float(np.mean(run_times)), 4) if run_times else None,
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
    }
    write_result(out / "record.json", rec, finite=True)
    return rec
