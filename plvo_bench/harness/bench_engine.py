"""Engine benchmark: the same suite frames rendered by the plain serial loop (one process,
``render_scenario`` per sequence), ``local`` with 1 and 2 workers and ``ray`` with 2, each
into a fresh cache; frames/s, speed-up and engine overhead vs serial, and whether every
engine wrote the same bytes. Writes ``results/bench_engine.json``.

A warm-up render first fills drjit's on-disk kernel cache, so no timed run pays the JIT
compilation the others then reuse.
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

from ..atomic import write_json
from ..dataset.cache import cache_digest
from ..provenance import RESULTS, machine_info
from ..suites import load_suite
from .engines import EngineConfig
from .suite import plan, render_suite

ENGINES = {"local-1": EngineConfig("local", workers=1), "local-2": EngineConfig("local", workers=2),
           "ray-2": EngineConfig("ray", workers=2)}


def _serial(suite_path: Path, cache: Path) -> float:
    """The loop without any engine: every sequence rendered in this process, one after another."""
    from .render_job import render_scenario

    planned = plan(load_suite(suite_path), cache, create=True)
    t0 = time.perf_counter()
    for p in planned:
        render_scenario(p.entry.scenario_file, p.entry.dir, conditions=[p.condition], progress=False,
                        cache_dir=p.entry.dir / ".textures")
    return time.perf_counter() - t0


def bench_engine(suite_path: str | Path = "suites/tiny.toml", out_json: str | Path | None = None) -> dict:

    suite_path = Path(suite_path)
    frames = sum(s.scenario.drive.frames * len(s.conditions) for s in load_suite(suite_path).sequences)
    with tempfile.TemporaryDirectory(prefix="plvo-bench-engine-") as tmp:
        tmp = Path(tmp)
        render_suite(suite_path, tmp / "warmup", EngineConfig("local", workers=1), progress=False)
        walls = {}
        for name, cfg in ENGINES.items():
            t0 = time.perf_counter()
            render_suite(suite_path, tmp / name, cfg, progress=False)
            walls[name] = time.perf_counter() - t0
        walls["serial"] = _serial(suite_path, tmp / "serial")  # last: it imports Mitsuba here
        digests = {name: cache_digest(tmp / name) for name in walls}
    ref = digests["serial"]
    engines = {name: {"wall_s": round(w, 2), "frames_per_s": frames / w,
                      "speedup_vs_local1": walls["local-1"] / w,
                      "overhead_vs_serial_pct": 100.0 * (w / walls["serial"] - 1.0),
                      "identical_to_serial": digests[name] == ref} for name, w in walls.items()}
    result = {"benchmark": "engine", "suite": str(suite_path), "frames": frames, "engines": engines,
              "identical_bytes": all(e["identical_to_serial"] for e in engines.values()),
              "files_compared": len(ref),
              "note": "wall time of `suite render` per engine (process start, Mitsuba import, variant probe and "
                      "scene load included); tiny frames make those fixed costs dominate",
              "machine": machine_info(), "date": time.strftime("%Y-%m-%dT%H:%M:%S")}
    out = Path(out_json) if out_json else RESULTS / "bench_engine.json"
    write_json(out, {**result, "json": str(out)})
    return {**result, "json": str(out)}
