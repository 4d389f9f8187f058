"""Robustness curves: VO error and tracking along one physical knob (``bench sweep``)."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

PANELS = (
    ("ate_rmse_m", "ATE RMSE (m)"),
    ("seg_trans_pct", "segment drift (%)"),
    ("tracked_pct", "frames tracked (%)"),
)
LOG_Y = ("ate_rmse_m", "seg_trans_pct")  # methods differ by 10-100x: one linear axis hides the good ones


def _band(ax, c: dict, colour, label: str) -> None:
    """The reference without an x (clear in a fog sweep): a dashed line and its CI band."""
    ax.axhline(c["mean"], color=colour, ls="--", lw=1, label=label)
    if np.isfinite(c["lo"]) and np.isfinite(c["hi"]):
        ax.axhspan(c["lo"], c["hi"], color=colour, alpha=0.12)


def _series(ax, xs, cis: list[dict], colour, label: str) -> None:
    mean = np.array([c["mean"] for c in cis], float)
    lo = np.array([c["lo"] for c in cis], float)
    hi = np.array([c["hi"] for c in cis], float)
    ax.plot(xs, mean, "o-", color=colour, label=label, ms=4)
    ok = np.isfinite(lo) & np.isfinite(hi)
    if ok.any():
        ax.fill_between(np.asarray(xs)[ok], lo[ok], hi[ok], color=colour, alpha=0.18, lw=0)


def _panel(ax, r: dict, key: str, ylabel: str, series: dict[str, callable]) -> None:
    on_axis = r["order"] if r["reference_on_axis"] else r["order"][1:]
    xs = [r["conditions"][n]["x"] for n in on_axis]
    for i, (label, get) in enumerate(series.items()):
        colour = f"C{i}"
        _series(ax, xs, [get(r["conditions"][n]) for n in on_axis], colour, label)
        if not r["reference_on_axis"]:
            _band(ax, get(r["conditions"][r["reference"]]), colour, f"{label}: {r['reference']}")
    if r["log_x"]:
        ax.set_xscale("log")
        # tick the swept values themselves: a sweep spans few decades, log minor labels collide
        ax.set_xticks(xs)
        ax.xaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%.3g"))
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    if key in LOG_Y:
        ax.set_yscale("log")
    if r["harder"] == "down":
        ax.invert_xaxis()  # harder to the right on every curve
    ax.set_xlabel(r["x_label"])
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)


def robustness_curve(r: dict, path: Path) -> Path:
    """One PNG: feature repeatability and, per method, ATE / drift / tracked share with 95 % CIs."""
    methods = list(next(iter(r["conditions"].values())).get("vo", {}))
    fig, axes = plt.subplots(1, 1 + len(PANELS), figsize=(4.2 * (1 + len(PANELS)), 3.6))
    _panel(
        axes[0],
        r,
        "ref_orb_repeated",
        f"{r['reference']} ORB keypoints found again",
        {
            "share (ORB @ FAST 20)": lambda c: c["ref_orb_repeated"],
            "above chance": lambda c: c.get("ref_orb_above_chance", {"mean": np.nan, "lo": np.nan, "hi": np.nan}),
        },
    )
    if "noise_floor" in r:  # results written before the floor have none
        floor = r["noise_floor"]
        axes[0].axhline(
            floor["ref_orb_repeated"]["mean"], color="grey", ls=":", lw=1, label=f"{floor['condition']} (noise floor)"
        )
        if "ref_orb_above_chance" in floor:
            axes[0].axhline(
                floor["ref_orb_above_chance"]["mean"], color="grey", ls="-.", lw=1, label="its above chance"
            )
        axes[0].legend(fontsize=7)
    for ax, (key, ylabel) in zip(axes[1:], PANELS):
        _panel(ax, r, key, ylabel, {m: (lambda c, m=m, key=key: c["vo"][m][key]) for m in methods})
    axes[1].legend(fontsize=7)
    fig.suptitle(
        f"robustness along {r['knob']}: {r['drives']} drive(s), CIs over frames (features) / drives (VO)", fontsize=9
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
