"""Training loop for the P-point and L-point networks (CPU-feasible defaults).

``train_matcher`` takes labelled :class:`~plvo_bench.learned.pairs.MatchPair` items, so
the data source (synthetic homographies, rendered temporal or stereo pairs) is the
caller's choice and is recorded through ``data_seeds``. Checkpoints every
``checkpoint_every`` steps hold model, optimiser, step, curve and RNG states, so an
interrupted run resumes exactly where it stopped.
"""

from __future__ import annotations

import copy
import json
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from tqdm import tqdm

from .checkpoint import load_torch_file
from .glue_matcher import ConfigError, merge_config
from .line_gnn import LineGNN
from .loss import UNMATCHED, nll_loss
from .pairs import MatchPair
from .point_gnn import PointGNN

DEFAULT_CONF: dict[str, Any] = {
    "seed": 0,
    "steps": 1000,
    # 2e-3 and 1e-3 wrecked the identity-initialised network in 25-50 steps (held-out
    # recall fell to 0.005-0.04, measured in short pilots); 3e-4 refines it.
    "lr": 3e-4,
    "batch_pairs": 4,  # pairs per optimiser step (gradient accumulation, no padding)
    "max_points": 512,  # random subset per image and step: bounds CPU time and memory
    # glue-factory's balance of positive and dustbin terms. The paper's plain NLL mean
    # (None) is dominated by the dustbin terms and trained the network to reject most
    # matches (measured recall 0.09 vs 0.28).
    "loss_balance": 0.5,
    "grad_clip": 1.0,
    "checkpoint_every": 100,
    # Validation during training (0 = only at the end): precision/recall on at most
    # val_max_pairs of the validation pairs every val_every steps, kept in the record.
    "val_every": 0,
    "val_max_pairs": 48,
    # torch intra-op threads during training (None = leave as is). Small graphs run
    # faster on one thread, and much faster when other processes share the cores.
    "num_threads": None,
    "device": "cpu",  # cpu | cuda | auto (cuda when available)
    "model": {},  # overrides of the network's default config
    "lpoints": {},  # L-point sampling config saved with the lines network
    "vote": {},  # voting config saved with the lines network
}
# Both ends of every number above (plvo_bench.registry.check_range): far outside these a
# run is a typo, not an experiment (lr 30, 1e12 steps, 0 points per image).
CONF_RANGES: dict[str, tuple[float, float]] = {
    "seed": (0, 2**63 - 1),
    "steps": (1, 10_000_000),
    "lr": (1e-8, 1.0),
    "batch_pairs": (1, 1024),
    "max_points": (8, 16384),
    "loss_balance": (0.0, 1.0),
    "grad_clip": (0.0, 1e6),
    "checkpoint_every": (1, 10_000_000),
    "val_every": (0, 10_000_000),
    "val_max_pairs": (1, 100_000),
    "num_threads": (1, 1024),
}


def build_net(net: str, config: dict[str, Any]) -> PointGNN | LineGNN:
    if net == "points":
        return PointGNN(config.get("model"))
    if net == "lines":
        return LineGNN(config.get("model"), config.get("lpoints"), config.get("vote"))
    raise ConfigError(f"train_matcher: net must be 'points' or 'lines', got {net!r}")


def _subsample(n: int, k: int, rng: np.random.Generator) -> np.ndarray:
    return np.sort(rng.choice(n, k, replace=False)) if n > k else np.arange(n)


def pair_tensors(p: MatchPair, max_points: int, rng: np.random.Generator) -> dict[str, torch.Tensor]:
    """A random subset of at most ``max_points`` points per image. Image 1 keeps the
    partners of image 0's sampled positives first (independent subsets would drop most
    partners and turn their positives into dustbins), then random others; a positive
    whose partner is still dropped becomes a dustbin label."""
    i0 = _subsample(len(p.keypoints0), max_points, rng)
    if len(p.keypoints1) > max_points:
        partners = p.matches0[i0][p.matches0[i0] >= 0][:max_points]
        rest = np.setdiff1d(np.arange(len(p.keypoints1)), partners)
        extra = rng.choice(rest, min(max_points - len(partners), len(rest)), replace=False)
        i1 = np.sort(np.concatenate([partners, extra]).astype(np.int64))
    else:
        i1 = np.arange(len(p.keypoints1))
    new1 = np.full(len(p.keypoints1), -1, np.int64)
    new1[i1] = np.arange(len(i1))
    new0 = np.full(len(p.keypoints0), -1, np.int64)
    new0[i0] = np.arange(len(i0))

    def remap(m: np.ndarray, new: np.ndarray) -> np.ndarray:
        m = m.copy()
        pos = m >= 0
        m[pos] = np.where(new[m[pos]] >= 0, new[m[pos]], UNMATCHED)
        return m

    m0, m1 = remap(p.matches0[i0], new1), remap(p.matches1[i1], new0)

    def t(a, dtype=torch.float32):
        return torch.as_tensor(np.asarray(a), dtype=dtype)[None]

    return {
        "keypoints0": t(p.keypoints0[i0]),
        "scores0": t(p.scores0[i0]),
        "descriptors0": t(p.descriptors0[i0]),
        "image_size0": t(p.image_size0),
        "keypoints1": t(p.keypoints1[i1]),
        "scores1": t(p.scores1[i1]),
        "descriptors1": t(p.descriptors1[i1]),
        "image_size1": t(p.image_size1),
        "gt_matches0": t(m0, torch.long),
        "gt_matches1": t(m1, torch.long),
    }


def _resumable(cfg: dict[str, Any]) -> dict[str, Any]:
    """The config keys a resumed run must share with its checkpoint: the schedule length
    and thread count may change (resume to train longer), nothing else."""
    return {k: v for k, v in cfg.items() if k not in ("steps", "num_threads", "device")}


def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name not in ("cpu", "cuda") and not name.startswith("cuda:"):
        raise ConfigError(f"train_matcher: key 'device': expected 'cpu', 'cuda' or 'auto', got {name!r}")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"train_matcher: key 'device' is {name!r} but torch sees no CUDA device")
    return torch.device(name)


def _save(path: Path, obj: dict) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save(obj, tmp)
    tmp.replace(path)  # atomic: an interrupted save never leaves a broken checkpoint


def evaluate(model: torch.nn.Module, pairs: Sequence[MatchPair], max_points: int = 100000) -> dict[str, float]:
    """Mean loss, match precision and recall against the labels (ignored points excluded)."""
    model.eval()
    dev = next(model.parameters()).device
    rng = np.random.default_rng(0)
    losses, tp, n_pred, n_gt = [], 0, 0, 0
    with torch.no_grad():
        for p in pairs:
            d = {n: v.to(dev) for n, v in pair_tensors(p, max_points, rng).items()}
            out = model(d)
            losses.append(float(nll_loss(out["log_assignment"], d["gt_matches0"], d["gt_matches1"])["total"]))
            pred, gt = out["matches0"][0].cpu().numpy(), d["gt_matches0"][0].cpu().numpy()
            known = gt != -2
            tp += int(((pred == gt) & (pred >= 0) & known).sum())
            n_pred += int(((pred >= 0) & known).sum())
            n_gt += int((gt >= 0).sum())
    return {
        "loss": float(np.mean(losses)) if losses else float("nan"),
        "precision": tp / max(n_pred, 1),
        "recall": tp / max(n_gt, 1),
    }


def train_matcher(
    net: str,
    config: dict[str, Any] | None,
    data_pairs: Sequence[MatchPair],
    out_dir: str | Path,
    resume: bool = True,
    progress: bool = True,
    data_seeds: dict[str, Any] | None = None,
    val_pairs: Sequence[MatchPair] | None = None,
) -> dict[str, Any]:
    """Train the 'points' or 'lines' network; returns the record also written to
    ``out_dir/record.json`` (final weights: ``out_dir/model.pt``)."""
    cfg = merge_config("train_matcher", DEFAULT_CONF, config, ranges=CONF_RANGES)
    threads = torch.get_num_threads()
    if cfg["num_threads"]:
        torch.set_num_threads(int(cfg["num_threads"]))
    try:
        return _train(net, cfg, data_pairs, Path(out_dir), resume, progress, data_seeds, val_pairs)
    finally:
        torch.set_num_threads(threads)


def _train(net, cfg, data_pairs, out, resume, progress, data_seeds, val_pairs) -> dict[str, Any]:
    if not data_pairs:
        raise ConfigError("train_matcher: data_pairs is empty")
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg["seed"])
    rng = np.random.default_rng(cfg["seed"])
    dev = _device(cfg["device"])
    model = build_net(net, cfg).to(dev)
    opt = torch.optim.Adam(model.parameters(), lr=cfg["lr"])
    step, curve, elapsed, val_curve = 0, [], 0.0, []
    ckpt = out / "last.pt"
    if resume and ckpt.exists():
        st = load_torch_file(ckpt)  # weights_only: a checkpoint cannot run code
        if st["net"] != net or _resumable(st["config"]) != _resumable(cfg):
            raise ConfigError(
                f"{ckpt}: checkpoint was written for net={st['net']!r} with another config; "
                "use a new out_dir or resume=False"
            )
        model.load_state_dict(st["model"])
        opt.load_state_dict(st["optim"])
        step, curve, elapsed = st["step"], st["curve"], st["elapsed_s"]
        val_curve = st.get("val_curve", [])
        rng.bit_generator.state = st["np_rng"]
        torch.set_rng_state(st["torch_rng"])

    def record() -> dict[str, Any]:
        return {
            "net": net,
            "config": cfg,
            "model_config": model.conf,
            "data": {
                "n_pairs": len(data_pairs),
                "seeds": data_seeds,
                "n_positive": int(sum(p.n_positive for p in data_pairs)),
            },
            "step": step,
            "curve": curve,
            "val_curve": val_curve,
            "elapsed_s": elapsed,
            "torch": torch.__version__,
            "threads": torch.get_num_threads(),
        }

    val_sub = list(val_pairs or [])
    if len(val_sub) > cfg["val_max_pairs"]:  # a fixed, evenly spread subset: comparable points on the curve
        val_sub = [val_sub[int(i)] for i in np.linspace(0, len(val_sub) - 1, cfg["val_max_pairs"])]

    bar = None
    if progress:
        bar = tqdm(total=cfg["steps"], initial=step, desc=f"train {net}")
    model.train()
    while step < cfg["steps"]:
        t0 = time.perf_counter()
        opt.zero_grad()
        total = 0.0
        for k in rng.integers(0, len(data_pairs), cfg["batch_pairs"]):
            d = {n: v.to(dev) for n, v in pair_tensors(data_pairs[int(k)], cfg["max_points"], rng).items()}
            res = model(d)
            loss = nll_loss(res["log_assignment"], d["gt_matches0"], d["gt_matches1"], cfg["loss_balance"])["total"]
            (loss / cfg["batch_pairs"]).backward()
            total += float(loss.detach()) / cfg["batch_pairs"]
        if cfg["grad_clip"]:
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg["grad_clip"])
        opt.step()
        step += 1
        elapsed += time.perf_counter() - t0
        curve.append([step, total])
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{total:.3f}")
        if val_sub and cfg["val_every"] and step % cfg["val_every"] == 0:
            v = evaluate(model, val_sub)
            val_curve.append([step, v["loss"], v["precision"], v["recall"]])
            model.train()
        if step % cfg["checkpoint_every"] == 0 or step == cfg["steps"]:
            _save(
                ckpt,
                {
                    "net": net,
                    "config": cfg,
                    "model": model.state_dict(),
                    "optim": opt.state_dict(),
                    "step": step,
                    "curve": curve,
                    "elapsed_s": elapsed,
                    "val_curve": val_curve,
                    "np_rng": copy.deepcopy(rng.bit_generator.state),
                    "torch_rng": torch.get_rng_state(),
                },
            )
    if bar is not None:
        bar.close()
    rec = record()
    if val_pairs:
        rec["val"] = evaluate(model, val_pairs)
    _save(
        out / "model.pt",
        {
            "net": net,
            "model": {k: v.cpu() for k, v in model.state_dict().items()},
            "model_config": model.conf,
            "lpoints": cfg["lpoints"],
            "vote": cfg["vote"],
        },
    )
    (out / "record.json").write_text(json.dumps(rec, indent=1))
    return rec
