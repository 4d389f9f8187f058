"""Jinja2 rendering, the sortable-table model and the leaderboard page."""

from __future__ import annotations

import base64
import datetime as _dt
import hashlib
import re
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Iterable

import jinja2
from markupsafe import Markup

from .. import __version__
from ..atomic import write_text
from ..errors import PlvoError

HERE = Path(__file__).resolve().parent
DASH = "-"
# src/href/url() pointing at another host: the page would fetch it (offline rule broken)
REMOTE_REF = re.compile(
    r"""(?:\b(?:src|href|action|srcset)\s*=\s*["']?\s*|url\(\s*["']?)(?:[a-z][a-z0-9+.-]*:)?//""", re.IGNORECASE
)
NAV = (("index.html", "Dashboard"), ("report.html", "Report"), ("leaderboard.html", "Leaderboard"))


class HtmlError(PlvoError):
    pass


# ----------------------------------------------------------------------------- table model


@dataclass(frozen=True)
class Column:
    key: str  # used by #sort=KEY and data-key
    title: str
    num: bool = True  # numeric sort
    title_attr: str | None = None  # hover text


@dataclass(frozen=True)
class Cell:
    text: str
    value: Any = None  # sort value (None: '-', sorts last)
    css: str | None = None


@dataclass
class Row:
    key: str
    cells: list[Cell]
    css: str | None = None


@dataclass
class Table:
    id: str
    columns: list[Column]
    rows: list[Row] = field(default_factory=list)

    def add(self, key: str, cells: list[Cell], css: str | None = None) -> None:
        if len(cells) != len(self.columns):
            raise HtmlError(f"table '{self.id}': row '{key}' has {len(cells)} cells, expected {len(self.columns)}")
        self.rows.append(Row(key, cells, css))


def text(s: Any) -> Cell:
    return Cell(DASH, None, "na") if s is None else Cell(str(s), str(s), "text")


def num(v: Any, fmt: str = ".3f", scale: float = 1.0) -> Cell:
    """A number cell; None / NaN / non-numbers read '-' (sorted last)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or v != v or v in (float("inf"), float("-inf")):
        return Cell(DASH, None, "na")
    x = v * scale if scale != 1.0 else v
    return Cell(format(int(x) if fmt == "d" else x, fmt), repr(float(x)))


def pct_ci(v: Any, ci: Any) -> Cell:
    """'83.1 [80.2, 85.9]' from a ratio and an optional [lo, hi] ratio CI; sorts by the value."""
    c = num(v, ".1f", 100.0)
    if c.value is None or not (isinstance(ci, (list, tuple)) and len(ci) == 2 and None not in ci):
        return c
    return Cell(f"{c.text} [{100.0 * ci[0]:.1f}, {100.0 * ci[1]:.1f}]", c.value)


def slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]+", "-", s).strip("-") or "x"


# ----------------------------------------------------------------------------- rendering


@lru_cache(maxsize=1)
def environment():
    return jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(HERE / "templates")),
        autoescape=True,
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
    )


@lru_cache(maxsize=1)
def _assets() -> tuple[str, str]:
    return (HERE / "static" / "style.css").read_text(), (HERE / "static" / "table.js").read_text()


# Records script errors on the page element, so a headless browser test can read them.
ERROR_HOOK = (
    'window.addEventListener("error", function (e) { var d = document.documentElement; '
    'd.setAttribute("data-js-errors", (d.getAttribute("data-js-errors") || "") + (e.message || "error") + ";"); });'
)


def csp_hash(script: str) -> str:
    """A CSP source allowing exactly this inline script (its sha256, base64)."""
    return "'sha256-" + base64.b64encode(hashlib.sha256(script.encode("utf-8")).digest()).decode("ascii") + "'"


def render_page(template: str, out: str | Path, *, page: str, title: str, nav: Iterable = NAV, **context: Any) -> Path:
    """Render ``templates/<template>`` into ``out`` (atomic), with inline CSS/JS; the page's
    Content-Security-Policy allows its own two scripts by hash and no other."""
    css, js = _assets()
    html = (
        environment()
        .get_template(template)
        .render(
            page=page,
            title=title,
            nav=list(nav),
            css=Markup(css),
            js=Markup(js),
            error_hook=Markup(ERROR_HOOK),
            script_hashes=Markup(f"{csp_hash(ERROR_HOOK)} {csp_hash(js)}"),
            version=__version__,
            generated=_dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            **context,
        )
    )
    m = REMOTE_REF.search(html)
    if m:
        raise HtmlError(
            f"{out}: page '{template}' references a remote URL near {html[m.start() : m.end() + 40]!r}; "
            "expected only files of the output folder (offline page)"
        )
    out = Path(out)
    write_text(out, html)
    return out


# ----------------------------------------------------------------------------- leaderboard


def _mean(xs: list) -> float | None:
    xs = [x for x in xs if isinstance(x, (int, float)) and x == x]
    return sum(xs) / len(xs) if xs else None


def _summary_table(data: dict, kind: str, cols: list[str], res: dict, tid: str) -> Table:
    """Per column (condition or cross-condition track): AP (the headline), P and R with CIs."""
    metrics = (("ap", "AP", "average precision over the score threshold"), ("precision", "P", "precision"))
    metrics += (("recall", "R", "recall"),)
    t = Table(
        tid,
        [Column("matcher", "matcher", num=False), Column("method", "method", num=False)]
        + [
            Column(f"{slug(c)}_{m}", f"{c} {short}", title_attr=f"{long} % in {c} [95 % CI]")
            for c in cols
            for m, short, long in metrics
        ]
        + [Column(f"mean_{m}", f"mean {short}") for m, short, _ in metrics],
    )
    plugin_rows = _plugin_labels(data, kind)
    for label, per in res.items():
        cells = [text(label), text(_method_of(data, kind, label))]
        for c in cols:
            cells += [pct_ci(per[c].get(m), per[c].get(f"{m}_ci")) for m, _, _ in metrics]
        cells += [num(_mean([per[c].get(m) for c in cols]), ".1f", 100.0) for m, _, _ in metrics]
        t.add(slug(label), cells, "plugin" if label in plugin_rows else None)
    return t


def _detail_table(data: dict, kind: str, cols_: list[str], res: dict, tid: str, what: str) -> Table:
    cols = [
        Column("matcher", "matcher", num=False),
        Column(what, what, num=False),
        Column("precision", "P %"),
        Column("precision_lo", "P lo"),
        Column("precision_hi", "P hi"),
        Column("recall", "R %"),
        Column("recall_lo", "R lo"),
        Column("recall_hi", "R hi"),
    ]
    if kind == "lines":
        cols.append(Column("recall_visible", "R vis %", title_attr="recall over GT lines visible in the condition"))
    cols += [Column("M", "M"), Column("D", "D"), Column("time_ms", "ms / pair")]
    cols += [Column("ap", "AP %"), Column("ap_lo", "AP lo"), Column("ap_hi", "AP hi")]
    ths = [f"{t:g}" for t in data["protocol"].get("pose_auc_deg", [])]
    if kind == "points":
        cols += [Column(f"pose_auc{t}", f"AUC@{t} %", title_attr=f"relative-pose AUC at {t} deg") for t in ths]
    t = Table(tid, cols)
    plugin_rows = _plugin_labels(data, kind)
    for label, per in res.items():
        for c in cols_:
            s = per[c]
            pci, rci = s.get("precision_ci") or (None, None), s.get("recall_ci") or (None, None)
            aci = s.get("ap_ci") or (None, None)
            cells = [
                text(label),
                text(c),
                num(s["precision"], ".1f", 100.0),
                num(pci[0], ".1f", 100.0),
                num(pci[1], ".1f", 100.0),
                num(s["recall"], ".1f", 100.0),
                num(rci[0], ".1f", 100.0),
                num(rci[1], ".1f", 100.0),
            ]
            if kind == "lines":
                cells.append(num(s.get("recall_visible"), ".1f", 100.0))
            cells += [num(s["M"], "d"), num(s["D"], ".0f"), num(s["time_ms_median"], ".1f")]
            cells += [num(s.get("ap"), ".1f", 100.0), num(aci[0], ".1f", 100.0), num(aci[1], ".1f", 100.0)]
            if kind == "points":
                auc = s.get("pose_auc") or {}
                cells += [num(auc.get(th), ".1f", 100.0) for th in ths]
            t.add(f"{slug(label)}.{slug(c)}", cells, "plugin" if label in plugin_rows else None)
    return t


def _method_of(data: dict, kind: str, label: str) -> str | None:
    return next((e.get("method") for e in data[kind]["entries"] if e["label"] == label), None)


def _plugin_labels(data: dict, kind: str) -> set[str]:
    return {e["label"] for e in data[kind]["entries"] if e.get("plugin")}


def _plugin_list(data: dict) -> list[dict]:
    return [
        {"label": e["label"], **p}
        for kind in ("points", "lines")
        for e in data[kind]["entries"]
        for p in e.get("plugin") or []
    ]


def leaderboard_tables(data: dict) -> list[tuple[str, str, str, Table, Table]]:
    """(kind, title, detail heading, summary, detail) per table: conditions, then the
    cross-condition tracks (absent from a leaderboard.json written before them)."""
    out = []
    for kind, title in (("points", "Point matchers"), ("lines", "Line matchers")):
        res, cols = data[kind]["results"], data["conditions"]
        if res:
            out.append(
                (
                    kind,
                    title,
                    f"{title}: every condition",
                    _summary_table(data, kind, cols, res, f"{kind}-summary"),
                    _detail_table(data, kind, cols, res, f"{kind}-detail", "condition"),
                )
            )
    cross = data.get("cross") or {}
    tracks = [t["name"] for t in cross.get("tracks") or []]
    for kind, title in (("points", "Point matchers"), ("lines", "Line matchers")):
        res = (cross.get(kind) or {}) if tracks else {}
        if res:
            out.append(
                (
                    f"{kind}-cross",
                    f"{title} across conditions",
                    f"{title}: every cross-condition track",
                    _summary_table(data, kind, tracks, res, f"{kind}-cross-summary"),
                    _detail_table(data, kind, tracks, res, f"{kind}-cross-detail", "track"),
                )
            )
    return out


def write_leaderboard_page(
    data: dict, out: str | Path, *, image: str | None = None, nav: Iterable = (("leaderboard.html", "Leaderboard"),)
) -> Path:
    """``leaderboard.html`` from a leaderboard JSON dict (:class:`plvo_bench.eval.matcher_bench.LeaderboardResult`);
    ``image`` is a file name in the same folder (the bar plot) or None."""
    for key in ("conditions", "points", "lines", "gap", "pairs", "protocol", "sequences"):
        if key not in data:
            raise HtmlError(f"{out}: leaderboard data has no key '{key}' (expected a leaderboard.json of schema 1)")
    return render_page(
        "leaderboard.html.j2",
        out,
        page="leaderboard",
        title="Matcher leaderboard",
        nav=nav,
        data=data,
        tables=leaderboard_tables(data),
        plugins=_plugin_list(data),
        image=image,
        skipped=data.get("skipped", []),
        failed=data.get("failed") or [],
    )
