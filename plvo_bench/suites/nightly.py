"""`plvo-bench nightly SUITE`, `plvo-bench baseline accept RECORD` and `plvo-bench baseline
compare RECORD`: the regression gate.

``nightly`` renders what the dataset cache lacks (``suite render``), runs the suite's
methods on every cached (drive, condition) as work units (stochastic peers ``repeats``
times, see :mod:`plvo_bench.eval.gate`), and writes under ``--out``/<run id>/:

- ``record.json``: one result record (commit, machine id, package versions, dataset keys,
  seeds, per-drive and aggregate metrics, CPU time, speed ratios to the gate's reference
  method on the same drive, and the ``--benchmarks`` pytest-benchmark numbers);
- ``junit.xml``: one testcase per (method, condition, metric), a failure per regression;
- ``flags.json``: the gate's marks against the named baseline.

The record is compared with ``results/baselines/<name>.json`` (``--baseline``, default the
suite's name), a record someone accepted with ``baseline accept`` -- never "the last run",
so a slow drift cannot become the reference by itself (record, comparison and baselines:
:mod:`plvo_bench.eval.record`). The record and flags also go into
the SQLite history (:mod:`plvo_bench.eval.history`). Exit code 3 when anything regressed
or newly failed.
"""

from __future__ import annotations

import json
import logging
import resource
import sqlite3
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from tqdm import tqdm

from ..atomic import write_json, write_text
from ..dataset.identity import render_checksum
from ..errors import PlvoError
from ..eval.bench_gate import ingest_benchmarks
from ..eval.gate import Gate, gate_failed, load_gate, renders_note
from ..eval.history import add_record, open_history
from ..eval.junit import junit_xml
from ..eval.record import (
    DEFAULT_BASELINES,
    accepted_record,
    baseline_path,
    build_record,
    compare_with_baseline,
    load_baseline,
    read_record,
    run_metrics,
)
from ..jobs.main import available_suite
from ..paths import CHECKOUT, ensure_under, project_out, project_root
from ..runs.runner import read_json, run_method
from ..suites.cache import plan, vocab_plan
from ..suites.engines import EngineConfig, run_units, unit_failure
from ..suites.spec import Suite, as_suite, load_suite
from ..suites.units import render_suite
from ..vo import run_vo
from ..vo.methods import MethodsConfig, MethodSpec, builtin_config
from ..vo.orbslam3_runner import suite_vocabulary, uses_orb_vocab, with_vocab_config
from ..vo.peers import peer_of
from ..vo.validate import check_config

log = logging.getLogger(__name__)

DEFAULT_GATE = project_root() / "suites" / "gate.toml"
DEFAULT_HISTORY = project_root() / "results" / "history.sqlite"
DEFAULT_OUT = project_out("nightly")  # the project's out/, not the cwd's (plvo_bench.paths.project_root)
EXIT_REGRESSION = 3


# ----------------------------------------------------------------------------- run units


@dataclass(frozen=True)
class NightlyUnit:
    method: str
    mode: str
    mask: str
    sequence_dir: str
    run_dir: str
    config: dict | None
    label: str
    ids: dict = field(default_factory=dict)
    spec: MethodSpec | None = None  # the method as the command's --config / --set define it


def _cpu_now() -> float:
    """CPU seconds of this process and its waited-for children (ORB-SLAM3 runs in a child)."""
    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + ch.ru_utime + ch.ru_stime


def nightly_unit(u: NightlyUnit) -> dict:
    """Worker: one VO run, its metrics, the CPU time of the VO itself (not the evaluation) and
    ``wall_s``, the wall time of the whole unit (VO and evaluation: the JUnit case times)."""
    cpu: dict[str, float] = {}
    wall0 = time.perf_counter()

    def timed(seq, _name, *a, **k):
        spec = u.spec or builtin_config().spec(u.method)
        peer = peer_of(spec)
        inner = run_vo if peer is None else peer.run
        t0 = _cpu_now()
        try:
            return inner(seq, spec, *a, **k)
        finally:
            cpu["s"] = _cpu_now() - t0

    try:
        run_method(
            u.spec or u.method,
            u.sequence_dir,
            mode=u.mode,
            mask=u.mask,
            out=u.run_dir,
            config=u.config,
            runner=timed,
            progress=False,
            force=True,
        )
        m = read_json(Path(u.run_dir) / "metrics.json")
        # a run whose features came from the feature cache (tracking.feature_cache) timed the
        # cache, not the method: its speed metrics are left out, never recorded as the method's
        cached = bool((m.get("config") or {}).get("feature_cache"))
        metrics = run_metrics(m, None if cached else cpu.get("s"))
        if cached:
            metrics.pop("fps", None)
        return {"unit": u.label, "ok": True, "metrics": metrics, "wall_s": time.perf_counter() - wall0, **u.ids}
    except Exception as e:  # noqa: BLE001  (returned as a record: see engines.unit_failure)
        return {**unit_failure(u.label, e), "wall_s": time.perf_counter() - wall0, **u.ids}


def _planned_units(
    planned, entries, gate: Gate, root: Path, methods: MethodsConfig, vocab: Path | None = None
) -> list[NightlyUnit]:
    units = []
    # one digest per sequence (its manifest's file checksums): a baseline on other bytes is not compared
    renders = {str(p.entry.sequence_dir): render_checksum(p.entry.sequence_dir) for p in planned}
    for p in planned:
        for method, modes, mask in entries:
            spec = methods.spec(method)
            for mode in modes:
                label = f"{method}/{mode}"
                config = with_vocab_config(spec, None, vocab)
                for rep in range(gate.repeats_for(label, spec.stochastic)):
                    rd = root / "runs" / p.seq.name / p.condition / f"{method.replace('+', '-')}__{mode}__r{rep}"
                    ensure_under(root, rd, "run folder")
                    ids = {
                        "method": label,
                        "condition": p.condition,
                        "sequence": p.seq.name,
                        "key": p.entry.key,
                        "renders": renders[str(p.entry.sequence_dir)],
                        "repeat": rep,
                    }
                    units.append(
                        NightlyUnit(
                            method,
                            mode,
                            mask,
                            str(p.entry.sequence_dir),
                            str(rd),
                            config,
                            f"{label} on {p.label} #{rep}",
                            ids,
                            spec,
                        )
                    )
    return units


# ----------------------------------------------------------------------------- record


def _sequences(planned) -> list[dict]:
    return [
        {
            "sequence": p.seq.name,
            "condition": p.condition,
            "key": p.entry.key,
            "renders": render_checksum(p.entry.sequence_dir),
            "seed": p.seq.scenario.meta.seed,
            "frames": p.frames,
            "dir": p.entry.dir.name,  # relative to the cache root: the record is read on other machines
        }
        for p in planned
    ]


# ----------------------------------------------------------------------------- nightly


def _ensure_rendered(suite: Suite, cache: Path, cfg: EngineConfig, variant: str | None, progress: bool, vocab: bool):
    """The suite's drives (and, when ``vocab``, ORB-SLAM3's vocabulary worlds) rendered: what
    the cache lacks is rendered first. A run without ORB-SLAM3 does not wait for its worlds."""
    planned = plan(suite, cache, variant)
    if not all(p.entry.complete for p in planned + (vocab_plan(suite, cache, variant) if vocab else [])):
        log.info("suite %s: rendering what the cache %s lacks", suite.name, cache)
        render_suite(suite, cache, cfg, variant=variant, progress=progress)
        planned = plan(suite, cache, variant)  # the entries it rendered are complete now
    return planned


def collect(
    suite: Suite | str | Path,
    cache: str | Path,
    root: Path,
    gate: Gate,
    *,
    methods: list[str] | None = None,
    config: MethodsConfig | None = None,
    cfg: EngineConfig | None = None,
    variant: str | None = None,
    baseline: str | None = None,
    progress: bool = True,
) -> dict:
    """Run the suite's methods on its cached drives (rendering what is missing) -> the record.
    ``config``: the methods (``--config`` / ``--set``, checked against the suite's methods
    before any work; default the shipped ones), kept in the record as its ``overrides``."""
    cfg = cfg or EngineConfig()
    methods_cfg = config or builtin_config()
    cache = Path(cache)
    suite = as_suite(suite)
    entries = available_suite(methods_cfg.suite, only=methods or suite.meta.methods, config=methods_cfg)
    check_config(methods_cfg, {m: modes for m, modes, _ in entries}, ("methods", "suite"))
    created = datetime.now(timezone.utc)
    t0 = time.perf_counter()
    needs_vocab = any(uses_orb_vocab(methods_cfg.spec(m)) for m, _, _ in entries)
    planned = _ensure_rendered(suite, cache, cfg, variant, progress, needs_vocab)
    vocab = None
    if needs_vocab:
        vocab = suite_vocabulary(suite, vocab_plan(suite, cache, variant), cache, progress)
    units = _planned_units(planned, entries, gate, root, methods_cfg, vocab)
    bar = tqdm(total=len(units), desc=f"nightly {suite.name}", unit="run", disable=not progress)
    results = run_units(nightly_unit, units, cfg, lambda done: bar.update(done - bar.n))
    bar.close()
    for r in results:
        if not r.get("ok"):
            log.error("run %s failed: %s", r["unit"], r.get("error"))
    return build_record(
        suite.name,
        suite.path,
        _sequences(planned),
        results,
        gate,
        overrides=methods_cfg.overrides,
        baseline=baseline,
        created=created,
        wall_s=time.perf_counter() - t0,
    )


@dataclass
class NightlyResult:
    record: dict
    flags: list[dict]
    out: Path
    failed: bool
    record_file: Path | None = None
    history_error: str | None = None  # the history row could not be written (queued for the next run)
    renders_note: str | None = None  # one line when the baseline was made on other renders


def nightly(
    suite_path: str | Path,
    cache: str | Path = Path("cache"),
    out: str | Path = DEFAULT_OUT,
    *,
    gate_path: str | Path | None = None,
    baseline: str | None = None,
    baselines: str | Path = DEFAULT_BASELINES,
    history: str | Path | None = DEFAULT_HISTORY,
    benchmarks: str | Path | None = None,
    methods: list[str] | None = None,
    config: MethodsConfig | None = None,
    cfg: EngineConfig | None = None,
    variant: str | None = None,
    progress: bool = True,
) -> NightlyResult:
    """Collect a record, compare it with the named baseline, write record/flags/JUnit/history.
    ``config``: the methods (``--config`` / ``--set``; default the shipped ones)."""
    suite = load_suite(suite_path)
    gate = load_gate(gate_path or suite.gate_path or DEFAULT_GATE)  # --gate, else the suite's, else the shipped
    name = baseline or suite.name
    base = load_baseline(name, baselines, suite.name, explicit=baseline is not None)
    run_root = Path(out) / suite.name
    root = run_root / "pending"
    record = collect(
        suite,
        cache,
        root,
        gate,
        methods=methods,
        config=config,
        cfg=cfg,
        variant=variant,
        baseline=name if base else None,
        progress=progress,
    )
    if benchmarks:
        record["benchmarks"] = ingest_benchmarks(benchmarks, gate.meta.reference)
    flags = compare_with_baseline(record, base, gate)
    # the files go into the pending folder first: a full disk leaves 'pending' (resumed by the
    # next nightly), never a record folder without its record
    root.mkdir(parents=True, exist_ok=True)
    write_json(root / "record.json", record)
    write_json(root / "flags.json", flags)
    write_text(root / "junit.xml", junit_xml(record, flags, gate))
    final = run_root / record["run_id"]
    root.rename(final)
    error = store_history(history, record, flags, final / "record.json") if history else None
    note = renders_note(record, base) if base else None
    return NightlyResult(record, flags, final, gate_failed(flags), history_error=error, renders_note=note)


def _pending_file(history: Path) -> Path:
    return history.with_name(history.name + ".pending.json")


def store_history(history: str | Path, record: dict, flags: list[dict], record_file: Path) -> str | None:
    """Add the record (and any earlier one whose write failed) to the SQLite history. A
    locked, corrupt or full database costs the history row, never the record or the gate's
    verdict: the record is queued beside the history and retried on the next nightly; the
    reason is returned (None: all written)."""
    history = Path(history)
    pending_file = _pending_file(history)
    queue = _read_pending(pending_file)
    todo = [q for q in queue if Path(q) != record_file.resolve()] + [str(record_file.resolve())]
    written: list[str] = []
    error = None
    try:
        with _closing(open_history(history)) as conn:
            for q in todo:
                if Path(q) == record_file.resolve():
                    add_record(conn, record, flags)
                elif Path(q).is_file():
                    rec = read_record(q)
                    flags_file = Path(q).with_name("flags.json")
                    old_flags = json.loads(flags_file.read_text()) if flags_file.is_file() else []
                    add_record(conn, rec, old_flags)
                written.append(q)
    except (sqlite3.Error, OSError, PlvoError, ValueError) as e:
        error = f"{history}: {type(e).__name__}: {e}"
    left = [q for q in todo if q not in written]
    try:
        if left:
            write_json(pending_file, left)
        elif pending_file.exists():
            pending_file.unlink()
    except OSError as e:
        error = (error or "") + f"; the retry queue {pending_file} could not be written either ({e.strerror or e})"
    return error


def _read_pending(path: Path) -> list[str]:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return []
    return [str(q) for q in data if isinstance(q, str)] if isinstance(data, list) else []


class _closing:
    def __init__(self, conn):
        self.conn = conn

    def __enter__(self):
        return self.conn

    def __exit__(self, *exc):
        self.conn.close()


def accept_baseline(
    record_path: str | Path,
    name: str | None = None,
    baselines: str | Path = DEFAULT_BASELINES,
    *,
    allow_overrides: bool = False,
) -> Path:
    """Store a record as the baseline ``name`` (default: its suite's name)."""
    rec = read_record(record_path)
    name = name or rec["suite"]
    p = baseline_path(name, baselines)
    rec = accepted_record(rec, name, record_path, allow_overrides=allow_overrides)
    write_json(p, rec)
    return p


def compare_record(
    record_path: str | Path,
    *,
    gate_path: str | Path | None = None,
    baseline: str | None = None,
    baselines: str | Path = DEFAULT_BASELINES,
    out: str | Path | None = None,
) -> NightlyResult:
    """Gate an existing record again: against another baseline or under changed rules (the
    comparison is a pure function of record, baseline and rules, so nothing is rerun).
    Writes flags.json and junit.xml into ``out`` when given, never over the record's own.
    Rules: ``gate_path``, else the file the record was gated by (when it is here), else the shipped."""
    record = read_record(record_path)
    gate = load_gate(gate_path or _recorded_gate(record) or DEFAULT_GATE)
    name = baseline or record["suite"]
    base = load_baseline(name, baselines, record["suite"], explicit=True)
    flags = compare_with_baseline(record, base, gate)
    folder = Path(out) if out else Path(record_path).parent
    if out:
        folder.mkdir(parents=True, exist_ok=True)
        write_json(folder / "flags.json", flags)
        write_text(folder / "junit.xml", junit_xml(record, flags, gate))
    note = renders_note(record, base) if base else None
    return NightlyResult(record, flags, folder, gate_failed(flags), Path(record_path), renders_note=note)


def _recorded_gate(record: dict) -> Path | None:
    """The gate file a record names (checkout-relative, see paths.project_path), if present."""
    name = record.get("gate_file")
    p = CHECKOUT / name if isinstance(name, str) and name else None
    return p if p is not None and p.is_file() else None


# ----------------------------------------------------------------------------- CLI


def _summary(res: NightlyResult) -> str:
    counts: dict[str, int] = {}
    for f in res.flags:
        counts[f["mark"]] = counts.get(f["mark"], 0) + 1
    lines = [
        f"{f['method']} {f['condition']} {f['metric']}: {f['mark']} ({_num(f['baseline_value'])} -> "
        f"{_num(f['value'])}, CI of the change [{_num(f['ci_low'])}, {_num(f['ci_high'])}])"
        for f in res.flags
        if f["mark"] in ("regressed", "improved", "new failure", "fixed", "too little compared")
    ]
    if res.renders_note:
        lines.append(res.renders_note)
    tally = ", ".join(f"{n} {k}" for k, n in sorted(counts.items())) or "no baseline: nothing compared"
    lines.append(f"nightly {res.record['suite']}: {tally}; record {res.record_file or res.out / 'record.json'}")
    return "\n".join(lines)


def _num(v) -> str:
    return "-" if v is None else f"{v:.4g}"
