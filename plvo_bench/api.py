"""The public Python API: one typed function per command, each returning a result object.

As evo's ``main_ape.ape()`` is what ``evo_ape`` calls, every ``plvo-bench`` command is a
function here that a script can call with the same meaning; the CLI (:mod:`plvo_bench.harness`)
only parses arguments and prints. Example::

    from plvo_bench import api

    seqs = api.render("scenarios/tiny.toml", "out/tiny")
    result = api.run("orb+lsd-lbd", seqs.sequences["clear"])
    print(result.ate_rmse_m, result.tracked_pct)

Methods come from the shipped ``plvo_bench/methods/*.toml`` layered with ``config`` (a
:class:`MethodsConfig`, see :func:`methods_config`: a ``--config`` file and ``--set`` lines in
the grammar of :mod:`plvo_bench.settings`), passed as an argument to each function and
checked against its work before any (as the CLI does).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from .jobs import leaderboard as _leaderboard
from .jobs.main import main_job as _main_job
from .jobs.render import DEFAULT_OUT, RenderStats, render_scenario
from .jobs.report import make_report
from .runs.runner import eval_run, run_method
from .scenario import load_scenario
from .suites.engines import EngineConfig
from .suites.nightly import NightlyResult, accept_baseline, compare_record
from .suites.nightly import nightly as _nightly
from .suites.units import render_suite, run_suite
from .viz.preview import make_preview
from .vo.methods import SECTIONS, MethodsConfig, builtin_config, load_config
from .vo.validate import check_config

__all__ = [
    "LeaderboardResult",
    "MainJobResult",
    "MethodsConfig",
    "NightlyResult",
    "RenderResult",
    "ReportResult",
    "RunResult",
    "baseline_accept",
    "baseline_compare",
    "evaluate",
    "leaderboard",
    "main_job",
    "methods",
    "methods_config",
    "nightly",
    "preview",
    "render",
    "report",
    "run",
    "suite_render",
    "suite_run",
]


# ----------------------------------------------------------------------------- results


@dataclass(frozen=True)
class RenderResult:
    """The sequence folder of each rendered condition and its timing."""

    out: Path
    sequences: dict[str, Path]
    stats: dict[str, RenderStats]


@dataclass(frozen=True)
class RunResult:
    """One run folder and its metrics (``metrics.json``)."""

    run_dir: Path
    metrics: dict

    @property
    def ate_rmse_m(self) -> float:
        return float(self.metrics["trajectory"]["ate"]["rmse"])

    @property
    def tracked_pct(self) -> float:
        return float(self.metrics["tracking"]["frames_tracked_pct"])

    @classmethod
    def of(cls, run_dir: Path) -> RunResult:
        return cls(Path(run_dir), json.loads((Path(run_dir) / "metrics.json").read_text()))


@dataclass(frozen=True)
class ReportResult:
    out: Path
    report: dict  # report.json

    @classmethod
    def of(cls, report_md: Path) -> ReportResult:
        out = Path(report_md).parent
        return cls(out, json.loads((out / "report.json").read_text()))


@dataclass(frozen=True)
class LeaderboardResult:
    out: Path
    leaderboard: dict  # leaderboard.json


@dataclass(frozen=True)
class MainJobResult:
    out: Path
    report: ReportResult
    failed_runs: list[dict]


# ----------------------------------------------------------------------------- methods


def methods_config(config_file: str | Path | None = None, sets: Iterable[str] = ()) -> MethodsConfig:
    """The shipped methods layered with a ``--config`` file and ``--set KEY=VALUE`` lines
    (canonical ``methods.NAME.conf.SECTION.KEY=VALUE`` or the shorthand ``NAME:SECTION.KEY=VALUE``)."""
    return load_config(config_file, list(sets))


def methods(config: MethodsConfig | None = None) -> dict[str, str]:
    """Name -> description of every VO method ``run`` accepts (``plvo-bench methods``)."""
    cfg = config or builtin_config()
    check_config(cfg, None, SECTIONS)
    return cfg.names()


# ----------------------------------------------------------------------------- commands


def render(
    scenario: str | Path,
    out: str | Path = DEFAULT_OUT,
    *,
    conditions: list[str] | None = None,
    frames: int | None = None,
    quality: str = "full",
    force: bool = False,
    progress: bool = True,
) -> RenderResult:
    """``plvo-bench render``: the scenario's conditions into ``out/<scenario>/<condition>``."""
    stats = render_scenario(
        scenario, out, conditions=conditions, frames=frames, quality=quality, force=force, progress=progress
    )
    name = load_scenario(scenario).name
    return RenderResult(Path(out), {c: Path(out) / name / c for c in stats}, stats)


def run(
    method: str,
    sequence: str | Path,
    *,
    mode: str = "both",
    mask: str = "none",
    out: str | Path | None = None,
    config: MethodsConfig | None = None,
    align: str = "none",
    force: bool = False,
    verify: bool = True,
    progress: bool = False,
) -> RunResult:
    """``plvo-bench run``: one VO method on one sequence, evaluated against its GT."""
    rd = run_method(
        method,
        sequence,
        mode,
        mask,
        out,
        methods=config or builtin_config(),
        align=align,
        verify=verify,
        force=force,
        progress=progress,
    )
    return RunResult.of(rd)


def evaluate(run_dir: str | Path, *, align: str | None = None, verify: bool = True) -> RunResult:
    """``plvo-bench eval``: the metrics of a run folder recomputed from its records."""
    eval_run(run_dir, align=align, verify=verify, progress=False)
    return RunResult.of(Path(run_dir))


def report(run_dirs: Sequence[str | Path], out: str | Path, *, with_plots: bool = True) -> ReportResult:
    """``plvo-bench report``: Table I / II, plots and notes of the runs."""
    return ReportResult.of(make_report([Path(d) for d in run_dirs], Path(out), with_plots=with_plots))


def leaderboard(
    sequences: Iterable[str | Path],
    out: str | Path,
    *,
    methods: list[str] | None = None,
    config: MethodsConfig | None = None,
    gap: int = 1,
    max_pairs: int | None = None,
    matchers: Iterable[str] = (),
    plugins: Iterable[str] = (),
    progress: bool = False,
    cross_conditions: Iterable[str] = _leaderboard.mb.CROSS_CONDITIONS,
    cross_gaps: Iterable[int] = _leaderboard.mb.CROSS_GAPS,
) -> LeaderboardResult:
    """``plvo-bench leaderboard``: matcher-only precision / recall / AP on the same detections,
    per condition and on the cross-condition tracks (``cross_conditions`` x ``cross_gaps``)."""
    cfg = config or builtin_config()
    pts, lns = _leaderboard.leaderboard_rows(cfg, methods)
    data = _leaderboard.leaderboard(
        sequences,
        out,
        gap=gap,
        max_pairs=max_pairs,
        point_entries=pts,
        line_entries=lns,
        matchers=matchers,
        plugin_specs=plugins,
        progress=progress,
        config=cfg,
        cross_conditions=cross_conditions,
        cross_gaps=cross_gaps,
    )
    return LeaderboardResult(Path(out), data)


def main_job(
    scenario: str | Path,
    out: str | Path = DEFAULT_OUT,
    *,
    conditions: list[str] | None = None,
    frames: int | None = None,
    quality: str = "full",
    methods: list[str] | None = None,
    config: MethodsConfig | None = None,
    force: bool = False,
) -> MainJobResult:
    """``plvo-bench all``: render, preview, the method suite on every condition, report, leaderboard."""
    report_md, failed = _main_job(
        scenario,
        out,
        conditions=conditions,
        frames=frames,
        quality=quality,
        methods=methods,
        force=force,
        config=config,
    )
    return MainJobResult(Path(out), ReportResult.of(report_md), failed)


def preview(sequence_root: str | Path, out: str | Path | None = None, frame: int | None = None) -> Path:
    """``plvo-bench preview``: the contact sheet of every condition of one frame."""
    return make_preview(sequence_root, out, frame)


def suite_render(
    suite: str | Path, cache: str | Path = "cache", *, engine: EngineConfig | None = None, progress: bool = False
) -> dict:
    """``plvo-bench suite render``: every (drive, condition) of the suite into the dataset cache."""
    return render_suite(suite, cache, engine, progress=progress)


def suite_run(
    suite: str | Path,
    cache: str | Path = "cache",
    out: str | Path | None = None,
    *,
    methods: list[str] | None = None,
    config: MethodsConfig | None = None,
    engine: EngineConfig | None = None,
    force: bool = False,
    progress: bool = False,
) -> dict:
    """``plvo-bench suite run``: the suite's methods on its cached drives, with a report."""
    return run_suite(suite, cache, out, engine, methods=methods, force=force, progress=progress, config=config)


def nightly(
    suite: str | Path,
    cache: str | Path = "cache",
    out: str | Path = Path("out") / "nightly",
    *,
    baseline: str | None = None,
    methods: list[str] | None = None,
    config: MethodsConfig | None = None,
    overrides: Sequence[str] = (),
    engine: EngineConfig | None = None,
    progress: bool = False,
) -> NightlyResult:
    """``plvo-bench nightly``: run the suite and gate it against an accepted baseline.
    ``overrides``: ``--set`` lines, a shortcut for ``config=methods_config(sets=overrides)``."""
    if overrides:
        if config is not None:
            raise TypeError("nightly: pass the --set lines in config (methods_config) or overrides, not both")
        config = methods_config(sets=overrides)
    return _nightly(suite, cache, out, baseline=baseline, methods=methods, config=config, cfg=engine, progress=progress)


def baseline_accept(record: str | Path, name: str | None = None, baselines: str | Path | None = None) -> Path:
    """``plvo-bench baseline accept``: make a nightly record the baseline later runs compare with."""
    return accept_baseline(record, name) if baselines is None else accept_baseline(record, name, baselines)


def baseline_compare(record: str | Path, *, baseline: str | None = None) -> NightlyResult:
    """``plvo-bench baseline compare``: gate a stored record again without rerunning it."""
    return compare_record(record, baseline=baseline)
