"""`plvo-bench suite render | run | list | bench-engine`: benchmark suites over the dataset cache.

``suite render`` renders every (drive, condition) of a suite that the content-addressed
cache (:mod:`plvo_bench.dataset.cache`) lacks, as (sequence, condition, frame range) work
units on an engine (:mod:`plvo_bench.harness.engines`). ``suite run`` runs the suite's
methods as (method, sequence) units on the cached sequences and writes a report with the
mean and 95 % bootstrap CI over drives per condition and method. ``suite list`` shows what
the cache holds. ``suite bench-engine`` times the engines against each other (bottom).
"""

from __future__ import annotations

import logging
import os
import socket
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..dataset.cache import (
    SEQUENCE_DIR,
    CacheError,
    cache_digest,
    check_entry,
    entry_for,
    sequence_key,
)
from ..dataset.writer import SequenceWriter
from ..errors import PlvoError
from ..eval.record import DRIFT_HEADLINE, drift_metrics, median_of_repeats
from ..jobs.main import _finished, available_suite
from ..jobs.render import prepare, render_scenario
from ..paths import ensure_under, project_out, project_path
from ..provenance import RESULTS, machine_info, write_result
from ..render.variant import select_variant
from ..runs.runner import read_json, run_dir_name, run_method
from ..suites.cache import DEFAULT_CACHE, Planned, plan, resolve_variant, vocab_plan, with_vocab
from ..suites.engines import EngineConfig, run_units, unit_failure
from ..suites.report import write_report
from ..suites.spec import Suite, SuiteSequence, as_suite, load_suite, vocab_sequences
from ..vo.methods import MethodsConfig, MethodSpec, builtin_config
from ..vo.orbslam3_runner import suite_vocabulary, uses_orb_vocab, with_vocab_config
from ..vo.validate import check_config

log = logging.getLogger(__name__)

DEFAULT_OUT = project_out("suites")  # the project's out/, not the cwd's (plvo_bench.paths.project_root)


def _worker_setup(variant: str, threads: int) -> None:
    """On the worker's main thread: Mitsuba imported, the key's variant set, drjit threads."""
    choice = select_variant(variant)
    if choice.name != variant:
        raise PlvoError(
            f"worker {socket.gethostname()}: renders with {choice.name!r}, but the cache key "
            f"was made for {variant!r} (unset PLVO_MITSUBA_VARIANT or pass --variant)"
        )
    if threads > 0 and choice.name != "scalar_rgb":
        import drjit as dr

        dr.set_thread_count(threads)


# ----------------------------------------------------------------------------- planning


def drive_length_m(seq: SuiteSequence) -> float:
    """Planned ego path length (builds the world and the drive; no rendering)."""
    p = prepare(seq.scenario).drive.T_world_left[:, :3, 3]
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def check_drive_lengths(suite: Suite) -> dict[str, float]:
    lengths = {}
    if suite.meta.min_drive_m <= 0:
        return lengths
    for s in suite.sequences:
        lengths[s.name] = length = drive_length_m(s)
        if length < suite.meta.min_drive_m:
            raise PlvoError(
                f"{suite.path}: sequence {s.name}: planned drive is {length:.1f} m, expected at "
                f"least suite.min_drive_m = {suite.meta.min_drive_m:g} m (more frames or speed)"
            )
    return lengths


# ----------------------------------------------------------------------------- render units


@dataclass(frozen=True)
class RenderUnit:
    scenario_file: str
    entry_dir: str
    condition: str
    start: int
    stop: int
    variant: str
    threads: int
    label: str


def render_unit(u: RenderUnit) -> dict:
    """Worker: render frames [start, stop) of one cached sequence (skips finished frames)."""
    try:
        _worker_setup(u.variant, u.threads)
        t0 = time.perf_counter()
        st = render_scenario(
            u.scenario_file,
            u.entry_dir,
            conditions=[u.condition],
            progress=False,
            cache_dir=Path(u.entry_dir) / ".textures",
            frame_range=(u.start, u.stop),
        )[u.condition]
        return {
            "unit": u.label,
            "ok": True,
            "rendered": st.frames_rendered,
            "skipped": st.frames_skipped,
            "wall_s": time.perf_counter() - t0,
            "pid": os.getpid(),
            "host": socket.gethostname(),
        }
    except Exception as e:  # noqa: BLE001  (returned as a record: see engines.unit_failure)
        return unit_failure(u.label, e)


def _units(planned: list[Planned], chunk: int, threads: int, full: bool = False) -> list[RenderUnit]:
    """Frame-range units of the unfinished entries (``full``: one whole-drive unit each,
    which only finalizes when every frame is already there)."""
    units = []
    for p in planned:
        if p.entry.complete:
            continue
        # Stale temporaries of a killed worker go now, while no unit writes into the folder.
        w = SequenceWriter(p.entry.dir, SEQUENCE_DIR, p.condition, with_line_contrast=True)
        ranges = [(0, p.frames)] if full else [(a, min(a + chunk, p.frames)) for a in range(0, p.frames, chunk)]
        for a, b in ranges:
            if full or not all(w.frame_done(i) for i in range(a, b)):
                units.append(
                    RenderUnit(
                        str(p.entry.scenario_file),
                        str(p.entry.dir),
                        p.condition,
                        a,
                        b,
                        p.variant,
                        threads,
                        f"{p.label}[{a}:{b}]",
                    )
                )
    return units


def _threads(cfg: EngineConfig) -> int:
    if cfg.threads:
        return cfg.threads
    if cfg.engine == "ray":
        return cfg.cpus_per_unit
    return max(1, (os.cpu_count() or 1) // cfg.worker_count())


def _raise_failures(records: list[dict], what: str) -> None:
    bad = [r for r in records if not r.get("ok")]
    for r in bad:
        log.error("%s unit %s failed:\n%s", what, r["unit"], r.get("traceback", r["error"]))
    if bad:
        raise PlvoError(f"{len(bad)} {what} units failed; first: {bad[0]['unit']}: {bad[0]['error']}")


def render_suite(
    suite_path: Suite | str | Path,
    cache: str | Path = DEFAULT_CACHE,
    cfg: EngineConfig | None = None,
    *,
    chunk: int | None = None,
    variant: str | None = None,
    progress: bool = True,
) -> dict:
    """Render what the cache lacks; returns a summary (entries, units, frames, seconds)."""
    cfg = cfg or EngineConfig()
    suite = as_suite(suite_path)
    lengths = check_drive_lengths(suite)
    # the training worlds of ORB-SLAM3's vocabulary (if the suite asks for one) come last:
    # the evaluation drives are what a user waits for
    planned = with_vocab(plan(suite, cache, variant, create=True), vocab_plan(suite, cache, variant, create=True))
    chunk = chunk or suite.meta.chunk_frames
    t0 = time.perf_counter()
    threads = _threads(cfg)
    units = _units(planned, chunk, threads)
    total = sum(p.frames for p in planned)
    before = sum(p.entry.frames_done() for p in planned)
    bar = tqdm(total=total, initial=before, desc=f"suite {suite.name}", unit="frame", disable=not progress)

    def tick(_units_done: int = 0) -> None:  # frames on disk are the progress, not units
        bar.n = sum(p.entry.frames_done() for p in planned)
        bar.refresh()

    records = run_units(render_unit, units, cfg, tick)
    _raise_failures(records, "render")
    # The manifest is written by the unit that finished a drive's last frame; a drive whose
    # manifest is missing (its finisher was killed after the frames) is finalized here.
    finals = run_units(render_unit, _units(planned, chunk, threads, full=True), cfg, tick)
    _raise_failures(finals, "finalize")
    tick()
    bar.close()
    missing = [p.label for p in planned if not p.entry.complete]
    if missing:
        raise PlvoError(f"suite {suite.name}: sequences still incomplete after rendering: {', '.join(missing)}")
    return {
        "suite": suite.name,
        "cache": str(cache),
        "engine": cfg.engine,
        "entries": len(planned),
        "units": len(units),
        "frames_rendered": sum(r.get("rendered", 0) for r in records + finals),
        "frames_total": total,
        "wall_s": time.perf_counter() - t0,
        "drive_lengths_m": lengths,
        "records": records + finals,
    }


# ----------------------------------------------------------------------------- list


def list_suite(suite_path: str | Path, cache: str | Path = DEFAULT_CACHE, variant: str | None = None) -> list[dict]:
    suite = load_suite(suite_path)
    rows = []
    own = {id(s) for s in suite.sequences}
    vocab = [s for s in vocab_sequences(suite) if id(s) not in own]
    for s in suite.sequences + vocab:
        v = resolve_variant(variant or s.scenario.render.variant)
        for c in s.conditions:
            entry = entry_for(cache, sequence_key(s.scenario, c, v), c)
            try:
                check_entry(entry)
                state = (
                    "complete"
                    if entry.complete
                    else (
                        f"partial {entry.frames_done()}/{s.scenario.drive.frames}" if entry.dir.exists() else "missing"
                    )
                )
            except CacheError:
                state = "STALE (refused)"
            rows.append(
                {
                    "sequence": s.name,
                    "condition": c,
                    "split": s.split if id(s) in own else "vocab",
                    "key": entry.key,
                    "state": state,
                    "dir": str(entry.dir),
                }
            )
    return rows


# ----------------------------------------------------------------------------- run units


@dataclass(frozen=True)
class RunUnit:
    method: str
    mode: str
    mask: str
    sequence_dir: str
    run_dir: str
    label: str
    config: dict | None = None
    spec: MethodSpec | None = None  # the method as the command's --config / --set define it


def run_unit(u: RunUnit) -> dict:
    """Worker: one VO run on one cached sequence; returns its headline numbers."""
    try:
        method = u.spec or u.method
        run_method(method, u.sequence_dir, mode=u.mode, mask=u.mask, out=u.run_dir, config=u.config, progress=False)
        return {"unit": u.label, "ok": True, **_headline(read_json(Path(u.run_dir) / "metrics.json"))}
    except Exception as e:  # noqa: BLE001
        return unit_failure(u.label, e)


def _headline(m: dict) -> dict:
    t = m["trajectory"]
    rpe = t.get("rpe_distance") or {}
    longest = [v for v in rpe.values() if v]
    match = m.get("matching") or {}
    return {
        "ate_rmse_m": t["ate"]["rmse"],
        "tracked_pct": m["tracking"]["frames_tracked_pct"],
        "path_length_m": t.get("path_length_m"),
        "rpe_trans_pct": longest[-1]["trans_pct"] if longest else None,
        "rpe_rot_deg_per_100m": longest[-1]["rot_deg_per_100m"] if longest else None,
        # KITTI-style segments and GT-restarted windows (None: a run evaluated before them)
        **{k: drift_metrics(t).get(k) for k in DRIFT_HEADLINE},
        # the VO's own temporal matches against the GT (None: the method exposes none, e.g. ORB-SLAM3)
        **{f"{k}_{r}": (match.get(f"{k}s") or {}).get(r) for k in ("point", "line") for r in ("precision", "recall")},
    }


def _run_units(
    planned: list[Planned],
    suite_entries,
    out: Path,
    force: bool,
    repeats: int = 1,
    vocab: Path | None = None,
    methods: MethodsConfig | None = None,
) -> tuple[list[RunUnit], list[dict], list[dict]]:
    """(units to run, their ids, records of finished runs); a stochastic method runs
    ``repeats`` times per sequence, into ``<run dir>__r<k>``; ORB-SLAM3 runs get ``vocab``.
    Names resolve through ``methods`` (default: the shipped methods)."""
    cfg = methods or builtin_config()
    units, ids, done = [], [], []
    for p in planned:
        for method, modes, mask in suite_entries:
            spec = cfg.spec(method)
            config = with_vocab_config(spec, None, vocab)
            reps = repeats if spec.stochastic else 1
            for mode, rep in ((m, r) for m in modes for r in range(reps)):
                name = run_dir_name(method, mode, mask) + (f"__r{rep}" if reps > 1 else "")
                rd = out / "runs" / p.seq.name / p.condition / name
                ensure_under(out, rd, "run folder")
                label = f"{method}/{mode} on {p.label}" + (f" (run {rep + 1}/{reps})" if reps > 1 else "")
                if not force and _finished(rd, p.entry.sequence_dir, spec, mode, mask, config):
                    done.append(
                        {
                            "unit": label,
                            "ok": True,
                            **_headline(read_json(rd / "metrics.json")),
                            **_ids(p, method, mode, rep),
                        }
                    )
                    continue
                units.append(RunUnit(method, mode, mask, str(p.entry.sequence_dir), str(rd), label, config, spec))
                ids.append(_ids(p, method, mode, rep))
    return units, ids, done


def _ids(p: Planned, method: str, mode: str, rep: int = 0) -> dict:
    return {"sequence": p.seq.name, "condition": p.condition, "method": f"{method}/{mode}", "repeat": rep}


def run_suite(
    suite_path: str | Path,
    cache: str | Path = DEFAULT_CACHE,
    out: str | Path | None = None,
    cfg: EngineConfig | None = None,
    *,
    methods: list[str] | None = None,
    compare: tuple[str, str] | None = None,
    variant: str | None = None,
    force: bool = False,
    progress: bool = True,
    config: MethodsConfig | None = None,
) -> dict:
    """Run the suite's methods on its cached sequences, write report.json / report.md.
    ``config``: the methods (``--config`` / ``--set``, checked against the suite's methods
    before anything else; default the shipped ones)."""
    cfg = cfg or EngineConfig()
    methods_cfg = config or builtin_config()
    suite = load_suite(suite_path)
    entries = available_suite(methods_cfg.suite, only=methods or suite.meta.methods, config=methods_cfg)
    check_config(methods_cfg, {m: modes for m, modes, _ in entries}, ("methods", "suite"))
    out = Path(out) if out else DEFAULT_OUT / suite.name
    planned = plan(suite, cache, variant)
    missing = [p.label for p in planned if not p.entry.complete]
    if missing:
        raise PlvoError(
            f"suite {suite.name}: {len(missing)} sequences are not in the cache {cache} (first: "
            f"{missing[0]}); run 'plvo-bench suite render {suite_path} --cache {cache}' first"
        )
    vocab = None
    if any(uses_orb_vocab(methods_cfg.spec(m)) for m, _, _ in entries):
        vocab = suite_vocabulary(suite, vocab_plan(suite, cache, variant), cache, progress)
    units, ids, done = _run_units(planned, entries, out, force, suite.meta.repeats, vocab, methods_cfg)
    bar = tqdm(total=len(units), desc=f"suite {suite.name} runs", unit="run", disable=not progress)
    records = run_units(run_unit, units, cfg, lambda done: bar.update(done - bar.n))
    bar.close()
    rows = median_of_repeats(done + [{**r, **i} for r, i in zip(records, ids)])
    return write_report(suite, rows, out / "report", compare=compare)


# ----------------------------------------------------------------------------- engine benchmark
# Here rather than in a module of its own: it renders through render_suite, and this
# module's `suite bench-engine` runs it (a module of its own would import this one and be
# imported by it).

BENCH_ENGINES = {
    "local-1": EngineConfig("local", workers=1),
    "local-2": EngineConfig("local", workers=2),
    "ray-2": EngineConfig("ray", workers=2),
    # One drjit thread per worker: one worker then uses one core, two use two, so the ratio
    # is the engine's own scaling. With the cores shared out (above) one worker already
    # renders on every core and a second has nothing left to add.
    "local-1-1t": EngineConfig("local", workers=1, threads=1),
    "local-2-1t": EngineConfig("local", workers=2, threads=1),
}
DEFAULT_BENCH_ENGINES = ("local-1", "local-2", "ray-2", "local-1-1t", "local-2-1t")


def _serial(suite_path: Path, cache: Path) -> float:
    """The loop without any engine: every sequence rendered in this process, one after another."""
    planned = plan(load_suite(suite_path), cache, create=True)
    t0 = time.perf_counter()
    for p in planned:
        render_scenario(
            p.entry.scenario_file,
            p.entry.dir,
            conditions=[p.condition],
            progress=False,
            cache_dir=p.entry.dir / ".textures",
        )
    return time.perf_counter() - t0


def bench_engine(
    suite_path: str | Path = "suites/tiny.toml",
    out_json: str | Path | None = None,
    engines: list[str] | tuple[str, ...] = DEFAULT_BENCH_ENGINES,
) -> dict:
    """Engine benchmark: the same suite frames rendered by the plain serial loop (one process,
    ``render_scenario`` per sequence) and by each of ``engines`` (names in
    :data:`BENCH_ENGINES`: ``local`` with 1 and 2 workers, ``ray`` with 2, and ``local`` with
    1 and 2 single-threaded workers), each into a fresh cache; frames/s, speed-up and engine
    overhead vs serial, and whether every engine wrote the same bytes. Writes
    ``results/bench_engine.json``.

    A warm-up render first fills drjit's on-disk kernel cache, so no timed run pays the JIT
    compilation the others then reuse."""
    unknown = [e for e in engines if e not in BENCH_ENGINES]
    if unknown or not engines:
        raise PlvoError(
            f"bench engine: unknown engine {unknown[:1] or engines}; expected some of {', '.join(BENCH_ENGINES)}"
        )
    suite_path = Path(suite_path)
    frames = sum(s.scenario.drive.frames * len(s.conditions) for s in load_suite(suite_path).sequences)
    with tempfile.TemporaryDirectory(prefix="plvo-bench-engine-") as tmp_name:
        tmp = Path(tmp_name)
        render_suite(suite_path, tmp / "warmup", EngineConfig("local", workers=1), progress=False)
        walls = {}
        for name in engines:
            cfg = BENCH_ENGINES[name]
            t0 = time.perf_counter()
            render_suite(suite_path, tmp / name, cfg, progress=False)
            walls[name] = time.perf_counter() - t0
        walls["serial"] = _serial(suite_path, tmp / "serial")  # last: it imports Mitsuba here
        digests = {name: cache_digest(tmp / name) for name in walls}
    ref = digests["serial"]
    table = {
        name: {
            "wall_s": round(w, 2),
            "frames_per_s": frames / w,
            "threads_per_worker": _threads(BENCH_ENGINES[name]) if name in BENCH_ENGINES else None,
            "speedup_vs_local1": walls["local-1"] / w if "local-1" in walls else None,
            "overhead_vs_serial_pct": 100.0 * (w / walls["serial"] - 1.0),
            "identical_to_serial": digests[name] == ref,
        }
        for name, w in walls.items()
    }
    result = {
        "benchmark": "engine",
        "suite": project_path(suite_path),
        "frames": frames,
        "engines": table,
        "identical_bytes": all(e["identical_to_serial"] for e in table.values()),
        # the engine's scaling with single-threaded workers: 2 workers vs 1
        "speedup_2_vs_1_worker_1t": (
            walls["local-1-1t"] / walls["local-2-1t"] if {"local-1-1t", "local-2-1t"} <= set(walls) else None
        ),
        "files_compared": len(ref),
        "note": "wall time of `suite render` per engine (process start, Mitsuba import, variant probe and "
        "scene load included); tiny frames make those fixed costs dominate",
        "machine": machine_info(),
        "date": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    out = Path(out_json) if out_json else RESULTS / "bench_engine.json"
    write_result(out, result)  # not its own path: the file is where it is
    return {**result, "json": str(out)}


# ----------------------------------------------------------------------------- CLI


def print_engine_bench(suite: str | Path, out_json: str | Path | None, engines=None) -> int:
    """Run the engine bench and print it (`suite bench-engine` and `bench engine`)."""
    r = bench_engine(suite, out_json=out_json, engines=tuple(engines or DEFAULT_BENCH_ENGINES))
    for name, e in r["engines"].items():
        vs = f", speed-up {e['speedup_vs_local1']:.2f}x vs local-1" if e["speedup_vs_local1"] is not None else ""
        print(
            f"{name:>10}: {e['frames_per_s']:.3f} frames/s{vs}, overhead {e['overhead_vs_serial_pct']:+.1f} % vs serial"
        )
    if r["speedup_2_vs_1_worker_1t"] is not None:
        print(f"2 vs 1 single-threaded workers: {r['speedup_2_vs_1_worker_1t']:.2f}x")
    print(f"identical bytes across engines: {r['identical_bytes']}; written {r['json']}")
    return 0
