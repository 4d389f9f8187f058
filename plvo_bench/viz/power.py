"""Power curves of the nightly gate: the share of seeded regressions flagged against their size."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from ..atomic import atomic_path  # noqa: E402


def power_figure(rows: list[dict], out: str | Path, *, power: float = 0.9) -> Path:
    """One panel per condition: flag rate over the relative effect, a line per (method, metric),
    the target power as a dashed line; the legend gives each line's simulated MDE."""
    conds = sorted({r["condition"] for r in rows}) or ["-"]
    cols = min(3, len(conds))
    nrows = math.ceil(len(conds) / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(5.2 * cols, 3.8 * nrows), squeeze=False)
    for ax, cond in zip(axes.flat, conds):
        for r in (r for r in rows if r["condition"] == cond):
            eff, rate = zip(*r["curve"]) if r["curve"] else ((), ())
            mde = r.get("mde_simulated")
            label = f"{r['method']} {r['metric']} (MDE {'-' if mde is None else f'{100 * mde:.0f} %'})"
            ax.plot([100 * e for e in eff], rate, marker="o", ms=3, label=label)
        ax.axhline(power, ls="--", c="grey", lw=0.8)
        ax.set(title=cond, xlabel="seeded regression (%)", ylabel="share flagged", ylim=(-0.02, 1.02))
        ax.legend(fontsize=6, loc="lower right")
    for ax in list(axes.flat)[len(conds) :]:
        ax.axis("off")
    fig.tight_layout()
    out = Path(out)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return out
