"""Inline SVG line charts (history plots): no matplotlib, no files, nothing to fetch."""

from __future__ import annotations

import math
from html import escape

from markupsafe import Markup

PALETTE = ("#0969da", "#cf222e", "#1a7f37", "#8250df", "#bf8700", "#1b7c83", "#e16f24", "#57606a", "#a40e26", "#0550ae")
W, H = 560, 250
LEFT, RIGHT, TOP, BOTTOM = 58, 150, 26, 44  # plot margins; the legend sits in the right one


def nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    """About ``n`` round tick values covering [lo, hi]."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return []
    if hi <= lo:
        pad = abs(lo) * 0.1 or 1.0
        lo, hi = lo - pad, hi + pad
    raw = (hi - lo) / max(n - 1, 1)
    mag = 10.0 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw)
    start = math.floor(lo / step) * step
    ticks, t = [], start
    while t <= hi + step * 0.5:
        ticks.append(round(t, 12))
        t += step
    return ticks


def _fmt(v: float) -> str:
    return f"{v:.4g}"


def line_chart(series: dict[str, list[tuple[str, float]]], title: str, y_label: str = "") -> Markup:
    """One line per series over the union of their x values (ISO timestamps: text order is
    time order), evenly spaced; every point has a hover title with its time and value."""
    xs = sorted({x for pts in series.values() for x, _ in pts})
    ys = [y for pts in series.values() for _, y in pts if math.isfinite(y)]
    pw, ph = W - LEFT - RIGHT, H - TOP - BOTTOM
    parts = [
        f'<svg class="chart" width="{W}" height="{H}" viewBox="0 0 {W} {H}" role="img" aria-label="{escape(title)}">',
        f'<text x="{LEFT}" y="16" font-size="13" font-weight="600">{escape(title)}</text>',
    ]
    if not xs or not ys:
        parts.append(f'<text x="{LEFT}" y="{TOP + ph / 2}" font-size="12" fill="#57606a">no values</text></svg>')
        return Markup("".join(parts))
    ticks = nice_ticks(min(ys), max(ys))
    lo, hi = ticks[0], ticks[-1] if ticks[-1] > ticks[0] else ticks[0] + 1.0

    def px(i: int) -> float:
        return LEFT + (pw * i / (len(xs) - 1) if len(xs) > 1 else pw / 2)

    def py(v: float) -> float:
        return TOP + ph * (1.0 - (v - lo) / (hi - lo))

    for t in ticks:
        parts.append(
            f'<line x1="{LEFT}" x2="{LEFT + pw}" y1="{py(t):.1f}" y2="{py(t):.1f}" stroke="#eaeef2"/>'
            f'<text x="{LEFT - 6}" y="{py(t) + 4:.1f}" font-size="11" text-anchor="end">{_fmt(t)}</text>'
        )
    parts.append(
        f'<text x="14" y="{TOP + ph / 2}" font-size="11" transform="rotate(-90 14 {TOP + ph / 2})" '
        f'text-anchor="middle">{escape(y_label)}</text>'
    )
    for i in sorted({0, len(xs) - 1}):
        parts.append(
            f'<text x="{px(i):.1f}" y="{H - BOTTOM + 16}" font-size="10" text-anchor="middle">'
            f"{escape(xs[i][:16])}</text>"
        )
    index = {x: i for i, x in enumerate(xs)}
    for k, (name, pts) in enumerate(series.items()):
        col = PALETTE[k % len(PALETTE)]
        good = [(index[x], y) for x, y in pts if math.isfinite(y)]
        if len(good) > 1:
            d = " ".join(f"{px(i):.1f},{py(y):.1f}" for i, y in good)
            parts.append(f'<polyline fill="none" stroke="{col}" stroke-width="1.8" points="{d}"/>')
        for i, y in good:
            parts.append(
                f'<circle cx="{px(i):.1f}" cy="{py(y):.1f}" r="3" fill="{col}">'
                f"<title>{escape(name)} {escape(xs[i])}: {_fmt(y)}</title></circle>"
            )
        ly = TOP + 14 * k
        parts.append(
            f'<rect x="{W - RIGHT + 10}" y="{ly}" width="10" height="10" fill="{col}"/>'
            f'<text x="{W - RIGHT + 24}" y="{ly + 9}" font-size="11">{escape(name[:22])}</text>'
        )
    parts.append("</svg>")
    return Markup("".join(parts))
