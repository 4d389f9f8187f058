"""Training loop for the P-point and L-point networks (CPU-feasible defaults).

``train_matcher`` takes labelled :class:`~plvo_bench.learned.pairs.MatchPair` items, so
the data source (synthetic homographies, rendered temporal or stereo pairs) is the
caller's choice and is recorded through ``data_seeds``. Checkpoints every
``checkpoint_every`` steps hold model, optimiser, step, curve, RNG states and the best
validation point so far, so an interrupted run resumes exactly where it stopped.

**Stages** (``stages``, a list of tables): a schedule of consecutive stages over one
global step count, each on its own data source (``source``, a key of the ``data_pairs``
mapping, e.g. ``homography`` pre-training then ``rendered`` 3D-GT fine-tuning) with its
own ``lr`` / ``batch_pairs`` / ``max_points`` / ``loss_balance`` (left out: the
``[train]`` values). A stage's ``steps`` is its length; the last stage runs until the
total ``steps`` (so ``--steps`` lengthens or shortens the fine-tune and a resumed run
crosses stage boundaries like a straight one). No stages = one stage on ``data_pairs``.

**Checkpoint selection** (``select``): at every validation the subset's precision /
recall / loss is scored; ``f1`` (default), ``precision``, ``recall`` or ``loss`` keeps the
best weights in ``best.pt`` and writes them as ``model.pt``; ``last`` keeps the last.
"""

from __future__ import annotations

import copy
import json
import logging
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch
from tqdm import tqdm

from .checkpoint import load_torch_file
from .glue_matcher import ConfigError, merge_config
from .lighterglue_net import LighterGlueNet
from .line_gnn import LineGNN
from .loss import UNMATCHED, nll_loss
from .pairs import MatchPair
from .point_gnn import PointGNN

log = logging.getLogger(__name__)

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
    # Validation score that picks the weights written as model.pt (see the module doc):
    # f1 | precision | recall | loss | last. The last step is always validated too.
    "select": "f1",
    "stages": [],  # [{name, source, steps, lr, batch_pairs, max_points, loss_balance}, ...]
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
SELECT = ("f1", "precision", "recall", "loss", "last")
# One stage of ``stages``: its name, data source and length, and the [train] keys it may
# set for itself (left out: the [train] value; ranges as there).
STAGE_KEYS = ("lr", "batch_pairs", "max_points", "loss_balance")
STAGE_DEFAULT: dict[str, Any] = {
    "name": "",
    "source": "rendered",
    "steps": 0,  # length; 0 only for the last stage, which runs until [train] steps
    **{k: DEFAULT_CONF[k] for k in STAGE_KEYS},
}
STAGE_RANGES: dict[str, tuple[float, float]] = {
    "steps": (0, 10_000_000),
    **{k: CONF_RANGES[k] for k in STAGE_KEYS},
}


def stage_plan(cfg: dict[str, Any], _prefix: str = "") -> list[dict[str, Any]]:
    """The schedule of a merged train config: one dict per stage with its ``name``,
    ``source``, ``start`` (first global step index) and ``end`` (one past the last; the
    last stage ends at ``steps``), and its own values of :data:`STAGE_KEYS`. Stages that
    a shorter ``steps`` cuts off are kept with ``start == end`` (never run). Raises
    ConfigError naming ``{_prefix}stages[i].key``."""
    stages = cfg.get("stages") or []
    if not isinstance(stages, list):
        raise ConfigError(f"train_matcher: config key '{_prefix}stages': expected a list of tables, got {stages!r}")
    if not stages:
        return [{"name": "train", "source": "rendered", "start": 0, "end": cfg["steps"], **_own(cfg)}]
    out, start, names = [], 0, set()
    for i, raw in enumerate(stages):
        where = f"{_prefix}stages[{i}]"
        if not isinstance(raw, dict):
            raise ConfigError(f"train_matcher: config key '{where}': expected a table, got {raw!r}")
        base = {**STAGE_DEFAULT, "name": f"stage{i}", **_own(cfg)}
        st = merge_config(
            "train_matcher", base, raw, _prefix=f"{where}.", ranges={f"{where}.{k}": r for k, r in STAGE_RANGES.items()}
        )
        last = i == len(stages) - 1
        if not isinstance(st["source"], str) or not st["source"]:
            raise ConfigError(f"train_matcher: config key '{where}.source': expected a data source name")
        if st["name"] in names:
            raise ConfigError(f"train_matcher: config key '{where}.name': stage names must differ, got {st['name']!r}")
        names.add(st["name"])
        if last and st["steps"]:
            raise ConfigError(
                f"train_matcher: config key '{where}.steps': the last stage runs until {_prefix}steps "
                f"({cfg['steps']}); leave its steps out"
            )
        if not last and st["steps"] < 1:
            raise ConfigError(f"train_matcher: config key '{where}.steps': expected a stage length >= 1, got 0")
        end = cfg["steps"] if last else min(start + st["steps"], cfg["steps"])
        out.append({"name": st["name"], "source": st["source"], "start": min(start, end), "end": end, **_own(st)})
        start = end
    return out


def _own(cfg: dict[str, Any]) -> dict[str, Any]:
    return {k: cfg[k] for k in STAGE_KEYS}


def stage_at(plan: list[dict[str, Any]], step: int) -> dict[str, Any]:
    """The stage that runs global step index ``step`` (0-based)."""
    for st in plan:
        if st["start"] <= step < st["end"]:
            return st
    return plan[-1]


def sources_needed(cfg: dict[str, Any]) -> list[str]:
    """Data sources the schedule of a merged train config reads, in stage order."""
    out: list[str] = []
    for st in stage_plan(cfg):
        if st["start"] < st["end"] and st["source"] not in out:
            out.append(st["source"])
    return out


def score(v: dict[str, float], select: str) -> float:
    """Higher is better: the validation number ``select`` names (loss negated)."""
    if select == "f1":
        p, r = v["precision"], v["recall"]
        return 2 * p * r / (p + r) if p + r > 0 else 0.0
    if select == "loss":
        return -v["loss"] if np.isfinite(v["loss"]) else -np.inf
    return float(v[select])


# The networks train_matcher trains and the pairs each learns from: 'lines-lg' is the
# pretrained LighterGlue fine-tuned on L-point pairs (lighterglue_net.py).
NET_KINDS = {"points": "points", "lines": "lines", "lines-lg": "lines"}


def build_net(net: str, config: dict[str, Any]) -> PointGNN | LineGNN | LighterGlueNet:
    if net == "points":
        return PointGNN(config.get("model"))
    if net == "lines":
        return LineGNN(config.get("model"), config.get("lpoints"), config.get("vote"))
    if net == "lines-lg":
        return LighterGlueNet(config.get("model"))
    raise ConfigError(f"train_matcher: net must be one of {sorted(NET_KINDS)}, got {net!r}")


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
    and thread count may change (resume to train longer), nothing else. Checkpoints from
    before ``select`` / ``stages`` existed read as the defaults they ran with."""
    full = {**{"select": "last", "stages": []}, **cfg}
    return {k: v for k, v in full.items() if k not in ("steps", "num_threads", "device")}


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


def train_config(config: dict[str, Any] | None) -> dict[str, Any]:
    """The merged, checked train config (stages and ``select`` included)."""
    cfg = merge_config("train_matcher", DEFAULT_CONF, config, ranges=CONF_RANGES)
    if cfg["select"] not in SELECT:
        raise ConfigError(f"train_matcher: config key 'select': expected one of {list(SELECT)}, got {cfg['select']!r}")
    stage_plan(cfg)
    return cfg


def train_matcher(
    net: str,
    config: dict[str, Any] | None,
    data_pairs: Sequence[MatchPair] | Mapping[str, Sequence[MatchPair]],
    out_dir: str | Path,
    resume: bool = True,
    progress: bool = True,
    data_seeds: dict[str, Any] | None = None,
    val_pairs: Sequence[MatchPair] | None = None,
) -> dict[str, Any]:
    """Train the 'points' or 'lines' network; returns the record also written to
    ``out_dir/record.json`` (final weights: ``out_dir/model.pt``). ``data_pairs``: the
    pairs, or {source: pairs} for a staged schedule (every stage's ``source`` a key)."""
    cfg = train_config(config)
    threads = torch.get_num_threads()
    if cfg["num_threads"]:
        torch.set_num_threads(int(cfg["num_threads"]))
    try:
        return _train(net, cfg, data_pairs, Path(out_dir), resume, progress, data_seeds, val_pairs)
    finally:
        torch.set_num_threads(threads)


def _data_by_source(
    data_pairs: Sequence[MatchPair] | Mapping[str, Sequence[MatchPair]], plan: list[dict[str, Any]]
) -> dict[str, Sequence[MatchPair]]:
    data = dict(data_pairs) if isinstance(data_pairs, Mapping) else {"rendered": data_pairs}
    if not isinstance(data_pairs, Mapping) and len({st["source"] for st in plan}) == 1:
        data = {plan[0]["source"]: data_pairs}  # one source: whatever its name
    for st in plan:
        if st["start"] >= st["end"]:
            continue
        if st["source"] not in data:
            raise ConfigError(
                f"train_matcher: stage {st['name']!r} reads source {st['source']!r}; data_pairs has {sorted(data)}"
            )
        if not len(data[st["source"]]):
            raise ConfigError(f"train_matcher: data_pairs[{st['source']!r}] (stage {st['name']!r}) is empty")
    return data


def _train(net, cfg, data_pairs, out, resume, progress, data_seeds, val_pairs) -> dict[str, Any]:
    plan = stage_plan(cfg)
    data = _data_by_source(data_pairs, plan)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg["seed"])
    rng = np.random.default_rng(cfg["seed"])
    dev = _device(cfg["device"])
    model = build_net(net, cfg).to(dev)
    opt = torch.optim.Adam(model.parameters(), lr=cfg["lr"])
    step, curve, elapsed, val_curve = 0, [], 0.0, []
    best: dict[str, Any] | None = None  # the best validation point so far
    best_model: dict[str, torch.Tensor] | None = None  # its weights (kept in last.pt too)
    ckpt, best_file = out / "last.pt", out / "best.pt"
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
        best, best_model = st.get("best"), st.get("best_model")
        rng.bit_generator.state = st["np_rng"]
        torch.set_rng_state(st["torch_rng"])

    def n_positive(pairs) -> int:
        labels = pairs.labels() if hasattr(pairs, "labels") else ((p.matches0, p.matches1) for p in pairs)
        return int(sum(int((m0 >= 0).sum()) for m0, _ in labels))

    final_source = next((st["source"] for st in reversed(plan) if st["start"] < st["end"]), plan[-1]["source"])

    def record() -> dict[str, Any]:
        fin = data[final_source]
        return {
            "net": net,
            "config": cfg,
            "model_config": model.conf,
            "data": {"n_pairs": len(fin), "seeds": data_seeds, "n_positive": n_positive(fin)},
            "stages": [
                {
                    **st,
                    "n_pairs": len(data[st["source"]]) if st["source"] in data else 0,
                    "n_positive": n_positive(data[st["source"]]) if st["source"] in data else 0,
                }
                for st in plan
            ],
            "step": step,
            "curve": curve,
            "val_curve": val_curve,
            "selected": best if cfg["select"] != "last" else None,
            "elapsed_s": elapsed,
            "torch": torch.__version__,
            "threads": torch.get_num_threads(),
        }

    def validate() -> None:
        nonlocal best, best_model
        v = evaluate(model, val_sub)
        val_curve.append([step, v["loss"], v["precision"], v["recall"]])
        model.train()
        if cfg["select"] == "last":
            return
        sc = score(v, cfg["select"])
        if best is None or sc > best["score"]:  # ties keep the earlier step
            best = {
                "step": step,
                "stage": stage_at(plan, step - 1)["name"],
                "select": cfg["select"],
                "score": sc,
                **{k: v[k] for k in ("loss", "precision", "recall")},
            }
            best_model = {k: t.detach().cpu().clone() for k, t in model.state_dict().items()}
            _save(best_file, {"net": net, "step": step, "model": best_model})

    # a fixed, evenly spread subset: comparable points on the curve (indexed first, so a
    # lazy pair list builds only the pairs it keeps)
    n_val = len(val_pairs) if val_pairs is not None else 0
    idx = np.linspace(0, n_val - 1, cfg["val_max_pairs"]).astype(int) if n_val > cfg["val_max_pairs"] else range(n_val)
    val_sub = [val_pairs[int(i)] for i in idx] if val_pairs is not None else []

    bar = None
    if progress:
        bar = tqdm(total=cfg["steps"], initial=step, desc=f"train {net}")
    model.train()
    current = None
    while step < cfg["steps"]:
        st = stage_at(plan, step)
        if st is not current:
            current = st
            log.info("train %s: stage %r (%s pairs) from step %d to %d", net, st["name"], st["source"], step, st["end"])
            if bar is not None:
                bar.set_description(f"train {net} [{st['name']}]")
        for g in opt.param_groups:
            g["lr"] = st["lr"]
        pairs, bs = data[st["source"]], st["batch_pairs"]
        t0 = time.perf_counter()
        opt.zero_grad()
        total = 0.0
        for k in rng.integers(0, len(pairs), bs):
            d = {n: v.to(dev) for n, v in pair_tensors(pairs[int(k)], st["max_points"], rng).items()}
            res = model(d)
            loss = nll_loss(res["log_assignment"], d["gt_matches0"], d["gt_matches1"], st["loss_balance"])["total"]
            (loss / bs).backward()
            total += float(loss.detach()) / bs
        if cfg["grad_clip"]:
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg["grad_clip"])
        opt.step()
        step += 1
        elapsed += time.perf_counter() - t0
        curve.append([step, total])
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{total:.3f}")
        if val_sub and ((cfg["val_every"] and step % cfg["val_every"] == 0) or step == cfg["steps"]):
            validate()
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
                    "best": best,
                    "best_model": best_model,
                    "np_rng": copy.deepcopy(rng.bit_generator.state),
                    "torch_rng": torch.get_rng_state(),
                },
            )
    if bar is not None:
        bar.close()
    if val_sub and (not val_curve or val_curve[-1][0] != step):
        validate()  # a resumed run that was already complete, or one with no val point yet
    rec = record()
    if val_pairs:
        rec["val_last"] = evaluate(model, val_pairs)
    if best is not None and best_model is not None and cfg["select"] != "last" and best["step"] != step:
        model.load_state_dict(best_model)  # the selected weights become model.pt
        if val_pairs:
            rec["val"] = evaluate(model, val_pairs)
    elif val_pairs:
        rec["val"] = rec["val_last"]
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
