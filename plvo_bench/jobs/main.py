"""The main job: render a scenario, preview it, run the method suite on every condition,
write the report (paper's Table I / Table II analogues plus plots).

``plvo-bench all scenarios/default.toml`` is README's first command. Every stage is
resumable: finished frames and finished runs (a run dir with metrics.json) are skipped.
"""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

from ..dataset.reader import open_sequence
from ..errors import PlvoError

# modules, not names: looked up at call time, so tests can swap hr.run_method / lb.leaderboard
from ..jobs import leaderboard as lb
from ..jobs.render import DEFAULT_OUT, render_scenario, select_conditions
from ..jobs.report import make_report
from ..paths import check_sequence_dirs, ensure_under, project_path, relative_path
from ..provenance import write_result
from ..runs import runner as hr
from ..runs.runner import run_dir_name
from ..scenario import load_scenario
from ..viz.preview import make_preview
from ..vo.methods import MethodError, MethodsConfig, MethodSpec, builtin_config
from ..vo.validate import check_config

log = logging.getLogger(__name__)

# (method, modes, mask), read from plvo_bench/methods/suite.toml (``--config`` / ``--set``
# change it for one job): Table I needs points / lines / both of the same method; the
# paper masks dynamic objects (SegFormer); we use the GT mask, the upper bound of that.
DEFAULT_SUITE: tuple[tuple[str, tuple[str, ...], str], ...] = builtin_config().suite


def suite_entry(
    method: str, modes: tuple[str, ...] = (), mask: str = "", config: MethodsConfig | None = None
) -> tuple[str, tuple[str, ...], str]:
    """A suite entry with its defaults filled in: the method's own mode, and the GT mask
    where the method accepts one (an external peer with its own front end may not)."""
    spec = (config or builtin_config()).spec(method)
    return method, tuple(modes) or (spec.mode,), mask or ("gt" if "gt" in spec.masks else spec.masks[0])


def available_suite(suite=DEFAULT_SUITE, only: list[str] | None = None, config: MethodsConfig | None = None):
    """The suite restricted to methods this install can run (a method's ``requires``: e.g.
    ORB-SLAM3 is an optional extra); a method outside the suite runs in its own default mode.
    Names resolve through ``config`` (``--config`` / ``--set``; default: the shipped ones)."""
    cfg = config or builtin_config()
    names = {n for n in cfg.names() if cfg.spec(n).available()}
    try:
        suite = [suite_entry(*s, config=cfg) for s in suite]
    except MethodError as e:  # a suite entry naming no registered method
        raise PlvoError(f"suite: {e}") from None
    if only:
        unknown = [m for m in only if m not in names]
        if unknown:
            raise PlvoError(
                f"--methods: unknown or unavailable method {unknown[0]!r}; expected some of {', '.join(sorted(names))}"
            )
        chosen = [s for s in suite if s[0] in only]
        chosen += [suite_entry(m, config=cfg) for m in only if m not in {s[0] for s in suite}]
        return chosen
    skipped = [s[0] for s in suite if s[0] not in names]
    if skipped:
        log.warning("skipping methods not available in this install: %s", ", ".join(skipped))
    return [s for s in suite if s[0] in names]


def _run_dir(root: Path, cond: str, method: str, mode: str, mask: str) -> Path:
    rd = root / "runs" / cond / run_dir_name(method, mode, mask)
    ensure_under(root, rd, "run folder")  # condition names come from a scenario file
    return rd


def _finished(
    rd: Path, seq_dir: Path, method: str | MethodSpec, mode: str, mask: str, config: dict | None = None
) -> bool:
    """A finished run of this very configuration; one of another configuration is refused
    (its numbers would be reported as this one's)."""
    if not (rd / "metrics.json").is_file():
        return False
    hr.check_resume(rd, hr.run_fingerprint(open_sequence(seq_dir), method, mode, mask, config))
    return True


def run_suite(
    sequence_root: Path,
    conditions: list[str],
    suite,
    *,
    force: bool = False,
    verify: bool = True,
    config: MethodsConfig | None = None,
) -> tuple[list[Path], list[dict]]:
    """Run every (condition, method, mode); a run that fails with a PlvoError is recorded
    and skipped so one broken method does not cost the rest of a nightly job. Method names
    resolve through ``config`` (default: the shipped methods)."""
    cfg = config or builtin_config()
    runs, failed = [], []
    for cond in conditions:
        seq_dir = sequence_root / cond
        for method, modes, mask in suite:
            spec = _spec_or_name(cfg, method)
            for mode in modes:
                rd = _run_dir(sequence_root, cond, method, mode, mask)
                if not force and _finished(rd, seq_dir, spec, mode, mask):
                    log.info("run %s exists, skipped (use --force to redo)", rd)
                    runs.append(rd)
                    continue
                log.info("running %s (%s, mask %s) on %s", method, mode, mask, seq_dir)
                try:
                    hr.run_method(spec, seq_dir, mode=mode, mask=mask, out=rd, verify=verify, force=force)
                except PlvoError as e:
                    log.error("run failed: %s (%s) on %s: %s", method, mode, cond, e)
                    failed.append({"condition": cond, "method": method, "mode": mode, "mask": mask, "error": str(e)})
                    continue
                runs.append(rd)
    return runs, failed


def _spec_or_name(cfg: MethodsConfig, method: str) -> MethodSpec | str:
    """The method as ``cfg`` defines it; a name it does not know stays a name (its run then
    fails with the list of known methods and is recorded, as any failed run)."""
    try:
        return cfg.spec(method)
    except MethodError:
        return method


def _leaderboard_stage(
    root: Path, conditions: list[str], methods: list[str] | None, config: MethodsConfig | None = None
) -> list[dict]:
    """Matcher-only leaderboard into the report folder (the config's default rows, or those
    of ``--methods``); a failure is recorded (as a failed run, so the job exits 3) instead of
    costing the finished report."""
    cfg = config or builtin_config()
    try:
        pts, lns = lb.leaderboard_rows(cfg, methods)
        if not pts and not lns:
            log.info("leaderboard skipped: no registered matcher among methods %s", methods)
            return []
        data = lb.leaderboard(
            [root / c for c in conditions],
            root / "report",
            point_entries=pts,
            line_entries=lns,
            config=cfg,
            check=False,
        )  # checked with the whole job's settings, before the renders
    except Exception as e:  # noqa: BLE001  (any bug here must not lose the suite's report)
        log.exception("leaderboard failed")
        return [
            {
                "condition": ",".join(conditions),
                "method": "leaderboard",
                "mode": "matchers",
                "mask": "gt",
                "error": f"{type(e).__name__}: {e}",
            }
        ]
    # a row whose plug-in failed is written as 'failed: REASON' beside the ranked ones; the job
    # reports it as a failed run too, so it exits 3 as `plvo-bench leaderboard` exits 1
    return [
        {
            "condition": ",".join(conditions),
            "method": f.get("method") or f["label"],
            "mode": f"matchers ({f.get('kind')} row {f['label']!r})",
            "mask": "gt",
            "error": f"failed: {f['reason']}",
        }
        for f in data.get("failed", [])
    ]


def main_job(
    scenario: str | Path,
    out: str | Path = DEFAULT_OUT,
    *,
    conditions: list[str] | None = None,
    frames: int | None = None,
    quality: str = "full",
    methods: list[str] | None = None,
    results: str | Path | None = None,
    force: bool = False,
    verify: bool = True,
    config: MethodsConfig | None = None,
) -> tuple[Path, list[dict]]:
    """Render -> preview -> run the suite -> report. Returns the report path and the
    failed runs (each: condition, method, mode, mask, error). ``config`` (``--config`` /
    ``--set``): the methods, suite and leaderboard rows (default: the shipped ones)."""
    return _main_job(
        scenario, Path(out), conditions, frames, quality, methods, results, force, verify, config or builtin_config()
    )


def _main_job(
    scenario: str | Path,
    out: Path,
    conditions: list[str] | None,
    frames: int | None,
    quality: str,
    methods: list[str] | None,
    results: str | Path | None,
    force: bool,
    verify: bool,
    cfg: MethodsConfig,
) -> tuple[Path, list[dict]]:
    sc = load_scenario(scenario)
    names = select_conditions(sc, conditions)
    suite = available_suite(cfg.suite, only=methods, config=cfg)
    rows = lb.leaderboard_rows(cfg, methods)
    known = cfg.names()
    runs = {**{m: () for m in lb.row_methods(*rows) if m in known}, **{m: modes for m, modes, _ in suite}}
    check_config(cfg, runs, ("methods", "suite", "leaderboard"))
    check_sequence_dirs(out, sc.name, names)
    render_scenario(scenario, out, conditions=names, frames=frames, quality=quality, force=force)
    root = out / sc.name
    preview = make_preview(root, root / "preview.png", conditions=names)
    runs, failed = run_suite(root, names, suite, force=force, verify=verify, config=cfg)
    if not runs:
        raise PlvoError(f"every run failed; first error: {failed[0]['error']}" if failed else "no runs to report")
    report = make_report(runs, root / "report", methods=cfg)
    failed += _leaderboard_stage(root, names, methods, cfg)
    report_dir = root / "report"
    write_result(
        report_dir / "job.json",
        {
            "scenario": project_path(scenario),
            "conditions": names,
            "frames": frames,
            "quality": quality,
            "config": list(cfg.sources),
            "suite": [{"method": m, "modes": list(modes), "mask": mask} for m, modes, mask in suite],
            # relative to job.json's folder: the output tree can move
            "runs": [relative_path(r, report_dir) for r in runs],
            "failed_runs": failed,
            "preview": relative_path(preview, report_dir),
        },
    )
    if results:
        dest = Path(results)
        if dest.exists():
            shutil.rmtree(dest)
        shutil.copytree(root / "report", dest)
        shutil.copy2(preview, dest / "preview.png")
        log.info("report copied to %s", dest)
    print(f"preview: {preview}\nreport:  {report}")
    for f in failed:
        print(f"FAILED run {f['method']} ({f['mode']}) on {f['condition']}: {f['error']}")
    return Path(report), failed
