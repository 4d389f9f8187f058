"""Inline SVG line charts (history plots): no matplotlib, no files, nothing to fetch."""

from __future__ import annotations

import math
from dataclasses import dataclass
from html import escape

from markupsafe import Markup

PALETTE = ("#0969da", "#cf222e", "#1a7f37", "#8250df", "#bf8700", "#1b7c83", "#e16f24", "#57606a", "#a40e26", "#0550ae")
W, H = 560, 250
LEFT, RIGHT, TOP, BOTTOM = 58, 150, 26, 44  # plot margins; the legend sits in the right one


DASHES = ("", "7 3", "2 3", "9 3 2 3", "4 2 1 2")  # per series: overlapping lines stay apart
DUP_DX = 4.0  # px: markers of a series identical to an earlier one sit this far right per duplicate
BASELINE_DASH = "5 4"


@dataclass(frozen=True)
class ChartPoint:
    """One point of a series: x (ISO time), y, and what its hover names."""

    x: str
    y: float
    run_id: str | None = None
    commit: str | None = None
    dirty: bool | None = None
    overrides: tuple[str, ...] = ()


def _step(span: float, n: int) -> float:
    raw = span / max(n - 1, 1)
    mag = 10.0 ** math.floor(math.log10(raw))
    return next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw * (1 - 1e-12))


def _tick(k: int, step: float) -> float:
    return float(f"{k * step:.12g}")  # 12 significant digits: 0.30000000000000004 -> 0.3


def nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    """3 to 8 round, increasing tick values with ticks[0] <= lo and ticks[-1] >= hi (the
    chart's range is the ticks': every value lands inside the plot)."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return []
    lo, hi = min(lo, hi), max(lo, hi)
    if hi - lo <= 1e-9 * max(abs(lo), abs(hi)):  # one value (or below float resolution): pad around it
        pad = abs(lo) * 0.1 or 1.0
        lo, hi = lo - pad, hi + pad
    step = _step(hi - lo, n)
    k0, k1 = math.floor(lo / step), math.ceil(hi / step)
    while _tick(k0, step) > lo:  # rounding may leave the end ticks just inside the data
        k0 -= 1
    while _tick(k1, step) < hi:
        k1 += 1
    return [_tick(k, step) for k in range(k0, k1 + 1)]


def _fmt(v: float) -> str:
    return f"{v:.4g}"


def _points(pts: list) -> list[ChartPoint]:
    """ChartPoints of a series given as ChartPoints or (x, y) pairs; non-finite y dropped."""
    out = [p if isinstance(p, ChartPoint) else ChartPoint(str(p[0]), float(p[1])) for p in pts]
    return [p for p in out if math.isfinite(p.y)]


def _hover(name: str, p: ChartPoint) -> str:
    parts = [name]
    if p.run_id:
        parts.append(f"run {p.run_id}")
    commit = (p.commit or "?")[:12] + (" (dirty)" if p.dirty else "")
    parts += [f"commit {commit}", f"{p.x}: {_fmt(p.y)}"]
    if p.overrides:
        parts.append("overrides: " + " ".join(p.overrides))
    return escape(" | ".join(parts))


def _identical(series: dict[str, list[ChartPoint]]) -> dict[str, str]:
    """name -> the earlier series it is identical to (same x and y at every point)."""
    first: dict[tuple, str] = {}
    out = {}
    for name, pts in series.items():
        key = tuple((p.x, p.y) for p in pts)
        if key and key in first:
            out[name] = first[key]
        else:
            first.setdefault(key, name)
    return out


def _marker(x: float, y: float, col: str, overridden: bool, title: str) -> str:
    """A filled circle; a hollow diamond for a run made with overrides (--set / --config)."""
    if overridden:
        d = f"M{x:.1f},{y - 5:.1f} L{x + 5:.1f},{y:.1f} L{x:.1f},{y + 5:.1f} L{x - 5:.1f},{y:.1f} Z"
        return (
            f'<path class="overridden" d="{d}" fill="#fff" stroke="{col}" stroke-width="1.6">'
            f"<title>{title}</title></path>"
        )
    return f'<circle cx="{x:.1f}" cy="{y:.1f}" r="3" fill="{col}"><title>{title}</title></circle>'


def line_chart(
    series: dict[str, list],
    title: str,
    y_label: str = "",
    baselines: dict[str, float] | None = None,
) -> Markup:
    """One line per series over the union of their x values (ISO timestamps: text order is
    time order), evenly spaced, each with its own dash pattern; every point has a hover title
    (series, run id, commit, time, value, overrides), a run made with overrides is a hollow
    diamond, a series identical to an earlier one has its markers offset and says so in the
    legend, and ``baselines`` (series -> value) are dashed horizontal lines."""
    pts_of = {name: _points(pts) for name, pts in series.items()}
    baselines = {k: float(v) for k, v in (baselines or {}).items() if k in pts_of and math.isfinite(v)}
    xs = sorted({p.x for pts in pts_of.values() for p in pts})
    ys = [p.y for pts in pts_of.values() for p in pts] + list(baselines.values())
    pw, ph = W - LEFT - RIGHT, H - TOP - BOTTOM
    parts = [
        f'<svg class="chart" width="{W}" height="{H}" viewBox="0 0 {W} {H}" role="img" aria-label="{escape(title)}">',
        f'<text x="{LEFT}" y="16" font-size="13" font-weight="600">{escape(title)}</text>',
    ]
    if not xs:
        parts.append(f'<text x="{LEFT}" y="{TOP + ph / 2}" font-size="12" fill="#57606a">no values</text></svg>')
        return Markup("".join(parts))
    ticks = nice_ticks(min(ys), max(ys))
    lo, hi = ticks[0], ticks[-1]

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
    parts += _series_parts(pts_of, baselines, {x: i for i, x in enumerate(xs)}, px, py)
    parts.append("</svg>")
    return Markup("".join(parts))


def _series_parts(pts_of, baselines, index, px, py) -> list[str]:
    same = _identical(pts_of)
    dup_n: dict[str, int] = {}
    parts, legend = [], []
    for k, (name, pts) in enumerate(pts_of.items()):
        col, dash = PALETTE[k % len(PALETTE)], DASHES[k % len(DASHES)]
        dx = 0.0
        if name in same:
            dup_n[same[name]] = dup_n.get(same[name], 0) + 1
            dx = DUP_DX * dup_n[same[name]]
        if name in baselines:
            y = py(baselines[name])
            parts.append(
                f'<line class="baseline" x1="{LEFT}" x2="{W - RIGHT}" y1="{y:.1f}" y2="{y:.1f}" stroke="{col}" '
                f'stroke-width="1.2" stroke-dasharray="{BASELINE_DASH}" opacity="0.8">'
                f"<title>{escape(name)} baseline: {_fmt(baselines[name])}</title></line>"
            )
        if len(pts) > 1:
            d = " ".join(f"{px(index[p.x]) + dx:.1f},{py(p.y):.1f}" for p in pts)
            da = f' stroke-dasharray="{dash}"' if dash else ""
            parts.append(f'<polyline fill="none" stroke="{col}" stroke-width="1.8"{da} points="{d}"/>')
        for p in pts:
            parts.append(_marker(px(index[p.x]) + dx, py(p.y), col, bool(p.overrides), _hover(name, p)))
        legend.append((name, col, dash, same.get(name)))
    return parts + _legend(legend, bool(baselines), any(p.overrides for pts in pts_of.values() for p in pts))


def _legend(entries, has_baseline: bool, has_overridden: bool) -> list[str]:
    parts, ly, x0 = [], TOP, W - RIGHT + 10
    for name, col, dash, twin in entries:
        da = f' stroke-dasharray="{dash}"' if dash else ""
        parts.append(
            f'<line x1="{x0}" x2="{x0 + 16}" y1="{ly + 5}" y2="{ly + 5}" stroke="{col}" stroke-width="2"{da}/>'
            f'<text x="{x0 + 20}" y="{ly + 9}" font-size="11">{escape(name[:20])}</text>'
        )
        ly += 14
        if twin is not None:
            parts.append(
                f'<text class="identical" x="{x0 + 20}" y="{ly + 8}" font-size="9" fill="#57606a">'
                f"identical to {escape(twin[:14])}</text>"
            )
            ly += 12
    if has_baseline:
        parts.append(
            f'<line x1="{x0}" x2="{x0 + 16}" y1="{ly + 5}" y2="{ly + 5}" stroke="#57606a" '
            f'stroke-dasharray="{BASELINE_DASH}"/><text x="{x0 + 20}" y="{ly + 9}" font-size="11">baseline</text>'
        )
        ly += 14
    if has_overridden:
        parts.append(
            f'<path d="M{x0 + 8},{ly} L{x0 + 13},{ly + 5} L{x0 + 8},{ly + 10} L{x0 + 3},{ly + 5} Z" fill="#fff" '
            f'stroke="#57606a"/><text x="{x0 + 20}" y="{ly + 9}" font-size="11">run with overrides</text>'
        )
    return parts
