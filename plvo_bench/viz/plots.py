"""Report figures (matplotlib, Agg backend, PNG). Each function writes one file and returns it.

Inputs are plain data read from run dirs (see :mod:`plvo_bench.eval.report`):
a *run* here is ``{"label": str, "condition": str, "dir": Path, "metrics": dict}``.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless: never needs a display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..eval import trajectory as tr  # noqa: E402

DPI = 110


def _save(fig, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix or '.png'}")
    # JPEG for photographs (match figures over noisy night frames are ~1 MB as PNG, ~0.15 MB here)
    extra = {"pil_kwargs": {"quality": 88}} if path.suffix.lower() in (".jpg", ".jpeg") else {}
    fig.savefig(tmp, dpi=DPI, bbox_inches="tight", **extra)
    plt.close(fig)
    os.replace(tmp, path)
    return path


def read_ape_csv(run_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    a = np.loadtxt(Path(run_dir) / "ape.csv", delimiter=",", skiprows=1, ndmin=2)
    return (a[:, 0], a[:, 1]) if a.size else (np.zeros(0), np.zeros(0))


def read_frames_csv(run_dir: Path) -> dict[str, np.ndarray]:
    with open(Path(run_dir) / "frames.csv") as fh:
        rows = list(csv.DictReader(fh))
    cols: dict[str, np.ndarray] = {}
    for k in rows[0].keys() if rows else []:
        try:
            cols[k] = np.array([float(r[k]) if r[k] != "" else np.nan for r in rows])
        except ValueError:
            cols[k] = np.array([r[k] for r in rows])
    return cols


def trajectories_top_view(runs: list[dict], path: Path, title: str) -> Path:
    """Estimated trajectories vs GT, x-y plane (the world is z-up)."""
    fig, ax = plt.subplots(figsize=(6, 5))
    gt = tr.read_tum(Path(runs[0]["dir"]) / "gt.tum").positions_xyz
    ax.plot(gt[:, 0], gt[:, 1], "k--", lw=2, label="GT")
    for r in runs:
        p = tr.read_tum(Path(r["dir"]) / "trajectory.tum").positions_xyz
        ax.plot(p[:, 0], p[:, 1], lw=1.3, label=r["label"])
    ax.plot(gt[0, 0], gt[0, 1], "ko", ms=5)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(title)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def ape_over_time(runs: list[dict], path: Path, title: str) -> Path:
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for r in runs:
        t, e = read_ape_csv(r["dir"])
        ax.plot(t - (t[0] if len(t) else 0.0), e, lw=1.2, label=r["label"])
    ax.set_xlabel("time since start (s)")
    ax.set_ylabel("APE (m)")
    ax.set_title(title)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def ape_boxplot(runs: list[dict], path: Path, title: str) -> Path:
    """One box per run, grouped by condition (paper Fig. 7b)."""
    runs = sorted(runs, key=lambda r: (r["condition"], r["label"]))
    data = [read_ape_csv(r["dir"])[1] for r in runs]
    fig, ax = plt.subplots(figsize=(max(4.0, 0.9 * len(runs) + 1.5), 4))
    ax.boxplot(data, showfliers=True)
    ax.set_xticks(range(1, len(runs) + 1))
    ax.set_xticklabels([f"{r['condition']}\n{r['label']}" for r in runs], fontsize=7, rotation=30, ha="right")
    ax.set_ylabel("APE (m)")
    ax.set_title(title)
    ax.grid(alpha=0.3, axis="y")
    return _save(fig, path)


def counts_per_frame(runs: list[dict], path: Path, title: str) -> Path:
    """Per-frame point detections / matches and line detections / matches, one curve per
    condition (paper Fig. 8)."""
    panels = (
        ("pt_D", "point detections"),
        ("pt_M", "point matches"),
        ("ln_D", "line detections"),
        ("ln_M", "line matches"),
    )
    fig, axes = plt.subplots(len(panels), 1, figsize=(7, 8), sharex=True)
    for r in sorted(runs, key=lambda r: r["condition"]):
        cols = read_frames_csv(r["dir"])
        idx = cols.get("index", np.zeros(0))
        keep = idx > 0  # frame 0 has nothing to match against
        for ax, (key, _) in zip(axes, panels):
            if key in cols:
                ax.plot(idx[keep], cols[key][keep], lw=1.1, label=r["condition"])
    for ax, (_, name) in zip(axes, panels):
        ax.set_ylabel(name, fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    axes[0].set_title(title)
    axes[-1].set_xlabel("frame")
    return _save(fig, path)


def _gray_rgb(img: np.ndarray) -> np.ndarray:
    a = np.asarray(img)
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    a = a[..., :3].astype(np.float64)
    return a / 255.0 if a.max() > 1.0 else a


def match_image(
    img_prev: np.ndarray,
    img_cur: np.ndarray,
    rec: Any,
    point_labels: np.ndarray,
    line_labels: np.ndarray,
    path: Path,
    title: str,
) -> Path:
    """Frame i above frame i+1. Point matches: green = correct, red = wrong, grey = no GT.
    Line matches: the two segments of a match share one colour; wrong ones are dashed."""
    a, b = _gray_rgb(img_prev), _gray_rgb(img_cur)
    H, W = a.shape[:2]
    pw = max(4.0, W / 100.0)  # panel width in inches: readable for tiny test images too
    fig, axes = plt.subplots(1, 2, figsize=(2 * pw + 0.5, pw * 2 * H / W + 0.8))
    fig.suptitle(title, fontsize=9)
    colours = {1: "lime", 0: "red", -1: "0.6"}
    for ax, sub in zip(axes, ("point matches", "line matches")):
        ax.imshow(np.vstack([a, b]), interpolation="nearest")
        ax.set_xlim(-0.5, W - 0.5)
        ax.set_ylim(2 * H - 0.5, -0.5)
        ax.axhline(H - 0.5, color="w", lw=0.8)
        ax.set_axis_off()
        ax.set_title(sub, fontsize=8)
    ax = axes[0]
    for (i, j), lab in zip(np.asarray(rec.point_matches).reshape(-1, 2), point_labels):
        p, q = rec.kpts_prev[i], rec.kpts_cur[j]
        ax.plot([p[0], q[0]], [p[1], q[1] + H], "-", color=colours[int(lab)], lw=0.8)
        ax.plot([p[0], q[0]], [p[1], q[1] + H], "o", color=colours[int(lab)], ms=2)
    cmap = plt.get_cmap("tab20")
    ax = axes[1]
    for k, ((i, j), lab) in enumerate(zip(np.asarray(rec.line_matches).reshape(-1, 2), line_labels)):
        c = cmap(k % 20)
        ls = "--" if int(lab) == 0 else "-"
        s, t = rec.lines_prev[i], rec.lines_cur[j]
        ax.plot([s[0], s[2]], [s[1], s[3]], ls, color=c, lw=2)
        ax.plot([t[0], t[2]], [t[1] + H, t[3] + H], ls, color=c, lw=2)
    return _save(fig, path)
