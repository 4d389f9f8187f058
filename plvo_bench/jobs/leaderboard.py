"""``plvo-bench leaderboard``: matcher-only precision / recall on the same detections (no VO).

The protocol and the scoring are :mod:`plvo_bench.eval.matcher_bench` (pairs of left
frames, detections shared by all rows, GT rules of :mod:`plvo_bench.eval.matching`). This
module resolves the rows -- the default entries from ``plvo_bench/methods/leaderboard.toml``
(``--config`` / ``--set``), ``--methods``, plug-in matchers / methods from outside packages
(:mod:`plvo_bench.plugins`: entry points ``plvo_bench.plugins`` or ``--plugin module:object``,
ranked with ``--matcher NAME``) -- opens the sequences and writes ``leaderboard.json``,
``leaderboard.md`` (:mod:`plvo_bench.eval.leaderboard_md`), ``leaderboard.png`` and
``leaderboard.html`` (a self-contained sortable page, :mod:`plvo_bench.html`; atomic writes).
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path
from typing import Iterable

import numpy as np

from .. import plugins
from ..atomic import atomic_path, write_text
from ..dataset.cache import entry_label
from ..dataset.reader import find_sequences, open_sequence
from ..eval import external_matches as xm
from ..eval import matcher_bench as mb
from ..eval.leaderboard import LeaderboardError
from ..eval.leaderboard_md import to_markdown
from ..eval.matcher_bench import BenchSequence
from ..html.pages import write_leaderboard_page
from ..paths import project_out, relative_path
from ..provenance import write_result
from ..runs.runner import condition_of
from ..vo.methods import MethodError, MethodsConfig, MethodSpec, builtin_config
from ..vo.validate import check_config

log = logging.getLogger(__name__)

# (VO method, row label), read from plvo_bench/methods/leaderboard.toml (``--config`` /
# ``--set`` change them for one command). Point rows use the method's point feature +
# matcher, line rows its line detector + descriptor + matcher.
DEFAULT_POINT_ENTRIES: tuple[tuple[str, str], ...] = builtin_config().point_entries
DEFAULT_LINE_ENTRIES: tuple[tuple[str, str], ...] = builtin_config().line_entries
DEFAULT_OUT = project_out("leaderboard")  # the project's out/, not the cwd's (plvo_bench.paths.project_root)


# ----------------------------------------------------------------------------- inputs


def expand_sequences(paths: Iterable[str | Path]) -> list[Path]:
    """Sequence folders: a path holding ``calib.json`` is one; any other folder expands to
    the sequence folders below it (e.g. ``out/default`` -> its condition folders)."""
    out = find_sequences(paths)
    if not out:
        raise LeaderboardError("leaderboard: no sequences given")
    return out


def entries_for_methods(
    methods: Iterable[str] | None,
    point_defaults: Iterable[tuple[str, str]] = DEFAULT_POINT_ENTRIES,
    line_defaults: Iterable[tuple[str, str]] = DEFAULT_LINE_ENTRIES,
    config: MethodsConfig | None = None,
) -> tuple[list, list]:
    """(point entries, line entries) for a subset of VO methods (None: the default rows).
    Default rows of those methods keep their labels; other methods (of ``config``, default
    the shipped ones, or registered) get a row per feature kind they have, labelled by name;
    unknown names and methods without matchers (e.g. ``orbslam3``, an external peer) have
    nothing to compare and are left out."""
    if methods is None:
        return list(point_defaults), list(line_defaults)
    cfg = config or builtin_config()
    wanted = list(dict.fromkeys(methods))
    pts = [e for e in point_defaults if e[0] in wanted]
    lns = [e for e in line_defaults if e[0] in wanted]
    for m in wanted:
        try:
            spec = cfg.spec(m)
        except MethodError:
            continue
        if spec.has_points and m not in {e[0] for e in pts}:
            pts.append((m, m))
        if spec.has_lines and m not in {e[0] for e in lns}:
            lns.append((m, m))
    return pts, lns


def leaderboard_rows(config: MethodsConfig, methods: Iterable[str] | None = None) -> tuple[list, list]:
    """The rows of a command (``--methods``, else the config's default rows) as
    ``(MethodSpec, label)``, resolved through ``config``; a name no layer defines stays a
    name (the bench skips it with a warning, as one whose modules do not import)."""
    pts, lns = entries_for_methods(methods, config.point_entries, config.line_entries, config)
    return [_resolved(e, config) for e in pts], [_resolved(e, config) for e in lns]


def _resolved(entry: tuple, config: MethodsConfig) -> tuple:
    name, label = entry
    try:
        return config.spec(name), label
    except MethodError:
        return entry


def row_methods(*entries: Iterable[tuple]) -> list[str]:
    """The VO method names of leaderboard rows (plug-in matcher rows are not methods)."""
    names = [e[0].name if isinstance(e[0], MethodSpec) else e[0] for rows in entries for e in rows]
    return [n for n in dict.fromkeys(names) if not n.startswith("plugin:")]


def _sequence_names(seqs: list[Path]) -> list[str]:
    """Column names, one per sequence and never shared (scores are keyed by them): the
    condition; where two share one, the dataset cache's ``name/condition`` or
    ``parent/condition``; the path relative to the sequences' common folder where even that is
    shared (a column name is no machine's absolute path)."""
    conds = [condition_of(p) for p in seqs]
    names = [c if conds.count(c) == 1 else (entry_label(p) or f"{p.parent.name}/{c}") for p, c in zip(seqs, conds)]
    base = Path(os.path.commonpath([p.resolve() for p in seqs])) if seqs else Path()
    return [n if names.count(n) == 1 else relative_path(p, base) for p, n in zip(seqs, names)]


# ----------------------------------------------------------------------------- main


def leaderboard(
    sequences: Iterable[str | Path],
    out_dir: str | Path,
    *,
    gap: int = 1,
    max_pairs: int | None = None,
    point_entries=DEFAULT_POINT_ENTRIES,
    line_entries=DEFAULT_LINE_ENTRIES,
    torch_threads: int | None = 1,
    progress: bool = True,
    matchers: Iterable[str] = (),
    plugin_specs: Iterable[str] = (),
    config: MethodsConfig | None = None,
    check: bool = True,
    cross_conditions: Iterable[str] = mb.CROSS_CONDITIONS,
    cross_gaps: Iterable[int] = mb.CROSS_GAPS,
    external_matches: Iterable[str] = (),
) -> dict:
    """Score every point / line matcher on the same detections of left-frame pairs
    ``(i, i + gap)`` of each sequence (a dataset root expands to its sequences); write
    ``leaderboard.json`` / ``.md`` / ``.png`` into ``out_dir`` and return the JSON dict.
    ``max_pairs`` caps the pairs per sequence (evenly spread). ``torch_threads`` sets
    torch's intra-op threads for the run (restored after; None leaves them alone).
    ``plugin_specs`` (``module:object``) load plug-ins besides the installed entry points;
    ``matchers`` adds the rows of those plug-in matchers / VO methods (:mod:`plvo_bench.plugins`).
    ``config`` (``--config`` / ``--set``) resolves method names, and, when ``check``, is
    checked against the rows before any work (:func:`plvo_bench.vo.validate.check_config`).
    ``cross_conditions`` / ``cross_gaps``: the cross-condition tracks (clear frame i against
    frame i + gap of each condition of the same drive; empty: none,
    :func:`plvo_bench.eval.matcher_bench.cross_tracks`).
    ``external_matches``: ``NAME=FILE.npz`` specs (repeatable per name, one file per sequence):
    matches files of outside systems (:mod:`plvo_bench.eval.external_matches`), rows
    ``NAME [external]`` scored on the same pairs."""
    t_start = time.perf_counter()
    cfg = config or builtin_config()
    unregistered: list[dict] = []
    point_entries, line_entries = with_plugin_rows(
        point_entries, line_entries, matchers, plugin_specs, cfg, unregistered=unregistered
    )
    if check:
        known = cfg.names()
        check_config(
            cfg, [m for m in row_methods(point_entries, line_entries) if m in known], ("methods", "leaderboard")
        )
    external = external_rows(external_matches)  # read and checked before any work
    seq_dirs = expand_sequences(sequences)
    opened = [
        BenchSequence(n, p, open_sequence(p), condition_of(p)) for p, n in zip(seq_dirs, _sequence_names(seq_dirs))
    ]
    res = mb.leaderboard(
        opened,
        point_entries,
        line_entries,
        gap=gap,
        max_pairs=max_pairs,
        torch_threads=torch_threads,
        progress=progress,
        cross_conditions=tuple(cross_conditions),
        cross_gaps=tuple(cross_gaps),
        external=external,
    )
    res.wall_s = time.perf_counter() - t_start  # opening the sequences included
    res.failed = unregistered + res.failed
    data = res.to_json()
    write_outputs(data, Path(out_dir))
    log.info("leaderboard: %d pairs in %.1f s -> %s", data["pairs"], data["wall_s"], out_dir)
    return data


def external_rows(specs: Iterable[str]) -> list[xm.ExternalRow]:
    """``NAME=FILE`` specs grouped by name (then by kind) into external rows."""
    by_name: dict[str, list[str]] = {}
    for spec in specs:
        name, path = xm.parse_external_spec(spec)
        by_name.setdefault(name, []).append(path)
    return [xm.load_external(name, paths) for name, paths in by_name.items()]


# Exit status of ``plvo-bench leaderboard`` (docs/leaderboard.md): 0 every row ranked; 1 the
# leaderboard is written but at least one (plug-in) row failed, listed under ``failed``;
# 2 (the CLI's) bad input, nothing written.
ROW_FAILED = 1


def exit_status(data: dict) -> int:
    """0 when every row was ranked, :data:`ROW_FAILED` when a row failed (the others are written)."""
    return ROW_FAILED if data.get("failed") else 0


def write_outputs(data: dict, out_dir: Path) -> None:
    """leaderboard.json / .md / .png / .html (atomic writes)."""
    write_result(out_dir / "leaderboard.json", data, finite=True)
    write_text(out_dir / "leaderboard.md", to_markdown(data))
    plot_leaderboard(data, out_dir / "leaderboard.png")
    write_leaderboard_page(data, out_dir / "leaderboard.html", image="leaderboard.png")


def with_plugin_rows(
    point_entries,
    line_entries,
    matchers: Iterable[str],
    plugin_specs: Iterable[str],
    config: MethodsConfig | None = None,
    *,
    unregistered: list[dict] | None = None,
) -> tuple[list, list]:
    """The given rows plus those of ``--matcher`` names, after loading the plug-ins. A
    plug-in that fails to import or to register is reported and skipped (its rows fail,
    :func:`plvo_bench.plugins.failed_reason`); a ``--matcher`` name nothing registered while a
    plug-in failed to load may be that plug-in's: it is appended to ``unregistered`` as a
    failed row (without such a failure it is a usage error)."""
    for spec in plugin_specs:
        plugins.load_plugin(spec, strict=False)
    plugins.load_entry_points()
    pts, lns = list(point_entries), list(line_entries)
    names = list(dict.fromkeys(matchers))
    if names:
        extra_p, extra_l = plugin_rows(names, config, unregistered=unregistered)
        pts += [e for e in extra_p if e not in pts]
        lns += [e for e in extra_l if e not in lns]
    return pts, lns


def plugin_rows(
    names: list[str], config: MethodsConfig | None = None, *, unregistered: list[dict] | None = None
) -> tuple[list, list]:
    """(point entries, line entries) for ``--matcher NAME...``: a plug-in matcher gives one
    row on the components it was registered with; a VO method name (plug-in, built in or
    of ``config``) gives a row per matcher kind it has. An unknown name raises, unless a
    plug-in failed to load and ``unregistered`` collects it as a failed row."""
    cfg = config or builtin_config()
    pts: list = []
    lns: list = []
    for name in names:
        e = plugins.matcher_entry(name)
        if e is not None:
            (pts if e.kind == "points" else lns).append((_plugin_spec(e), e.label))
            continue
        try:
            m = cfg.spec(name)
        except MethodError:
            if unregistered is None or not plugins.load_errors():
                raise plugins.PluginError(_unknown_matcher(name, cfg)) from None
            log.warning("leaderboard: %s", _unknown_matcher(name, cfg))
            unregistered.append(mb.failed_row(None, name, None, _unknown_matcher(name, cfg)))
            continue
        if m.has_points:
            pts.append((m, m.name))
        if m.has_lines:
            lns.append((m, m.name))
    return pts, lns


def _plugin_spec(e: plugins.MatcherEntry) -> MethodSpec:
    c = e.components
    if e.kind == "points":
        return MethodSpec(
            f"plugin:{e.name}",
            f"plug-in point matcher {e.name}",
            point_feature=c["point_feature"],
            point_matcher=e.name,
            mode="points",
            conf=c["conf"],
        )
    return MethodSpec(
        f"plugin:{e.name}",
        f"plug-in line matcher {e.name}",
        line_detector=c["line_detector"],
        line_descriptor=c["line_descriptor"],
        line_matcher=e.name,
        mode="lines",
        conf=c["conf"],
    )


def _unknown_matcher(name: str, config: MethodsConfig) -> str:
    known = plugins.matcher_names() + list(config.names())
    msg = f"--matcher '{name}': expected a plug-in matcher or a VO method, one of {', '.join(known)}"
    errors = plugins.load_errors()
    if errors:
        msg += "; plug-ins that failed to load: " + "; ".join(errors.values())
    return msg


# ----------------------------------------------------------------------------- outputs


def plot_leaderboard(data: dict, path: str | Path) -> Path:
    """AP (the headline), precision and recall bars per condition: one row for points, one for lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = [k for k in ("points", "lines") if data[k]["results"]] or ["points"]
    cols = data["conditions"]
    metrics = ("ap", "precision", "recall")
    fig, axes = plt.subplots(len(kinds), len(metrics), figsize=(18, 3.6 * len(kinds)), squeeze=False)
    x = np.arange(len(cols))
    for r, kind in enumerate(kinds):
        res = data[kind]["results"]
        w = 0.8 / max(len(res), 1)
        for c, metric in enumerate(metrics):
            ax = axes[r, c]
            for k, (label, per) in enumerate(res.items()):
                v = [np.nan if per[n].get(metric) is None else 100.0 * per[n][metric] for n in cols]
                ax.bar(x - 0.4 + w * (k + 0.5), v, w, label=label)
            ax.set_xticks(x, cols)
            ax.set_ylim(0, 100)
            name = "AP" if metric == "ap" else metric
            ax.set_ylabel(f"{name} %")
            ax.set_title(f"{kind[:-1]} matchers: {name}")
            ax.grid(axis="y", alpha=0.3)
        if res:  # beside the plots: inside, it hides the bars
            axes[r, -1].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path


# ----------------------------------------------------------------------------- CLI
