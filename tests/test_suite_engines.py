"""The tiny suite through every engine (identical bytes), resume after a killed worker,
`suite run` with its CI report. Each render stays at tiny size (96x72, 3 frames)."""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from plvo_bench.dataset.cache import cache_digest
from plvo_bench.suites.engines import EngineConfig
from plvo_bench.suites.units import list_suite, render_suite, run_suite

ROOT = Path(__file__).resolve().parents[1]
TINY_SUITE = ROOT / "suites" / "smoke.toml"  # 2 worlds x 2 conditions x 3 frames: mechanics, fast


@pytest.fixture(scope="module")
def local1(tmp_path_factory) -> Path:
    cache = tmp_path_factory.mktemp("suite_local1")
    s = render_suite(TINY_SUITE, cache, EngineConfig("local", workers=1), progress=False)
    assert s["frames_rendered"] == s["frames_total"] == 12 and s["entries"] == 4
    return cache


def _mtimes(cache: Path) -> dict[str, int]:
    return {str(p): p.stat().st_mtime_ns for p in cache.rglob("*.png")}


@pytest.mark.slow
def test_engines_write_identical_bytes(local1, tmp_path):
    ref = cache_digest(local1)
    assert len(ref) > 100
    render_suite(TINY_SUITE, tmp_path / "l2", EngineConfig("local", workers=2), progress=False)
    assert cache_digest(tmp_path / "l2") == ref
    # single-threaded workers (the engine bench's -1t rows): same bytes, drjit threads as asked
    from plvo_bench.suites.units import _threads

    assert _threads(EngineConfig("local", workers=2, threads=1)) == 1
    assert _threads(EngineConfig("local", workers=1)) == max(1, os.cpu_count() or 1)
    render_suite(TINY_SUITE, tmp_path / "l2t", EngineConfig("local", workers=2, threads=1), progress=False)
    assert cache_digest(tmp_path / "l2t") == ref
    pytest.importorskip("ray")
    render_suite(TINY_SUITE, tmp_path / "r2", EngineConfig("ray", workers=2), progress=False)
    assert cache_digest(tmp_path / "r2") == ref


def test_engine_bench_refuses_unknown_engines():
    from plvo_bench.errors import PlvoError
    from plvo_bench.suites.units import bench_engine

    with pytest.raises(PlvoError, match="unknown engine.*local-2-1t"):
        bench_engine(TINY_SUITE, engines=("local-3",))


def test_rerun_renders_nothing(local1):
    before = _mtimes(local1)
    s = render_suite(TINY_SUITE, local1, EngineConfig("local", workers=1), progress=False)
    assert s["units"] == 0 and s["frames_rendered"] == 0
    assert _mtimes(local1) == before
    assert {r["state"] for r in list_suite(TINY_SUITE, local1)} == {"complete"}


def _kill_first_worker_after_first_frame(cache: Path, done: threading.Event, killed: list) -> None:
    """Watch the cache; once a frame is finished, SIGKILL the spawned workers mid-drive (all
    of them: a busy machine may list another child of this process first)."""
    while not done.is_set():
        frames = [p for p in cache.rglob("right/*.png") if not p.name.startswith(".")]
        kids = multiprocessing.active_children()
        if frames and kids:
            killed.append({str(p): p.stat().st_mtime_ns for p in frames})
            for kid in kids:
                os.kill(kid.pid, signal.SIGKILL)
            return
        time.sleep(0.05)


@pytest.mark.slow
def test_resume_after_killed_worker(tmp_path):
    suite = tmp_path / "k.toml"
    suite.write_text(
        TINY_SUITE.read_text()
        .replace("frames = 3", "frames = 8")
        .replace('conditions = ["clear", "fog"]', 'conditions = ["clear"]')
        .replace("seeds = [11, 12]", "seeds = [11]")
        .replace("chunk_frames = 2", "chunk_frames = 8")
        .replace('"../scenarios/', f'"{ROOT}/scenarios/')
    )
    cache = tmp_path / "cache"
    done, killed = threading.Event(), []
    watcher = threading.Thread(target=_kill_first_worker_after_first_frame, args=(cache, done, killed))
    watcher.start()
    try:
        s = render_suite(suite, cache, EngineConfig("local", workers=1, retries=2), progress=False)
    finally:
        done.set()
        watcher.join()
    assert killed, "the watcher never saw a worker and a finished frame"
    assert s["frames_total"] == 8 and s["frames_rendered"] < 8, "the retry skipped the finished frames"
    after = _mtimes(cache)
    assert all(after[p] == t for p, t in killed[0].items()), "finished frames were not rendered again"
    from plvo_bench.dataset.reader import Sequence

    (row,) = list_suite(suite, cache)
    assert row["state"] == "complete"
    seq = Sequence.open(Path(row["dir"]) / "seq" / "clear")
    assert len(seq) == 8
    seq.verify_checksums()  # every file matches the manifest checksums: nothing lost or corrupt
    again = render_suite(suite, cache, EngineConfig("local", workers=1), progress=False)
    assert again["frames_rendered"] == 0 and _mtimes(cache) == after


@pytest.mark.slow
def test_suite_run_writes_ci_report(local1, tmp_path):
    rep = run_suite(TINY_SUITE, local1, tmp_path / "out", EngineConfig("local", workers=2), progress=False)
    assert not rep["failed"]
    assert set(rep["table"]) == {"clear", "fog"}
    ci = rep["table"]["clear"]["orb+lsd-lbd/both"]["ate_rmse_m"]
    assert ci["n"] == 2 and ci["lo"] <= ci["mean"] <= ci["hi"]
    # orb+lsd-lbd in points / lines / both mode (the main job's suite) x 2 drives x 2 conditions
    assert len(rep["rows"]) == 12 and Path(rep["markdown_path"]).read_text().count("| tiny_s1") == 12
    again = run_suite(
        TINY_SUITE,
        local1,
        tmp_path / "out",
        EngineConfig("local", workers=1),
        progress=False,
        compare=("orb+lsd-lbd/both", "orb+lsd-lbd/both"),
    )
    assert again["table"] == rep["table"], "finished runs are read back, not rerun"
    assert again["paired"]["clear"]["mean"] == 0.0
    assert again["paired"]["clear"]["relative"]["mean"] == 0.0
    # the VO's match precision / recall per condition and method, from each run's metrics.json
    row = next(r for r in rep["rows"] if r["method"] == "orb+lsd-lbd/both" and r["condition"] == "clear")
    m = json.loads(
        (
            tmp_path / "out" / "runs" / row["sequence"] / "clear" / "orb-lsd-lbd__both__mask-gt" / "metrics.json"
        ).read_text()
    )
    assert row["line_precision"] == m["matching"]["lines"]["precision"]
    pts = [r["point_recall"] for r in rep["rows"] if r["method"] == "orb+lsd-lbd/both" and r["condition"] == "clear"]
    assert rep["table"]["clear"]["orb+lsd-lbd/both"]["point_recall"]["mean"] == pytest.approx(np.mean(pts))
    assert rep["table"]["clear"]["orb+lsd-lbd/lines"]["point_precision"]["n"] == 0  # lines-only: no point matches
    assert "line P %" in Path(rep["markdown_path"]).read_text()


def test_leaderboard_reads_exactly_the_suites_current_entries(local1, tmp_path, capsys):
    import json
    import shutil

    from plvo_bench.cli import main as cli_main

    stale = local1 / "0000stale000000000000000"  # an old key's folder: a cache-root scan would pick it up
    first = next(p for p in local1.iterdir() if (p / "seq").is_dir())
    shutil.copytree(first, stale)
    try:
        args = ["leaderboard", "--suite", str(TINY_SUITE), "--cache", str(local1), "--out", str(tmp_path / "lb")]
        rc = cli_main([*args, "--max-pairs", "1", "--methods", "orb+lsd-lbd", "--no-progress"])
        assert rc == 0, capsys.readouterr().err
        seqs = json.loads((tmp_path / "lb" / "leaderboard.json").read_text())["sequences"]
        assert len(seqs) == 4 and not any("stale" in str(s) for s in seqs)
    finally:
        shutil.rmtree(stale)
    assert cli_main(["leaderboard", "--suite", str(TINY_SUITE), "--cache", str(tmp_path / "empty")]) == 2
    assert "not complete in the cache" in capsys.readouterr().err
    assert cli_main(["leaderboard", "--out", str(tmp_path / "x")]) == 2
    assert "no sequences" in capsys.readouterr().err


def test_progress_callback_counts_finished_units():
    """The run bars of 'suite run' / 'nightly' advance with the units that finished (they
    used to sit at 0 until the very end)."""
    from plvo_bench.suites.engines import run_units

    seen: list[int] = []
    units = [[("i", i)] for i in range(5)]
    records = run_units(dict, units, EngineConfig("local", workers=2), seen.append)
    assert records == [{"i": i} for i in range(5)]
    assert seen and seen == sorted(seen) and seen[-1] == 5 and 0 <= seen[0] <= 5


def _pool_workers(driver_pid: int) -> list[int]:
    """The spawned pool workers among a process's children (not its resource tracker)."""
    kids = []
    for task in Path(f"/proc/{driver_pid}/task").iterdir():
        kids += [int(k) for k in (task / "children").read_text().split()]
    out = []
    for k in kids:
        try:
            cmd = Path(f"/proc/{k}/cmdline").read_bytes().decode(errors="replace")
        except OSError:
            continue
        if "spawn_main" in cmd and "resource_tracker" not in cmd:
            out.append(k)
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"  # a zombie has exited; only its reaping is pending


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux /proc to find the workers")
def test_local_workers_die_with_a_killed_driver():
    """SIGKILL the driver mid-unit: its worker must not keep running the unit on its own."""
    import subprocess
    import sys

    driver = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import time; from plvo_bench.suites.engines import EngineConfig, run_units; "
            "run_units(time.sleep, [120.0], EngineConfig('local', workers=1))",
        ]
    )
    workers: list[int] = []
    try:
        deadline = time.monotonic() + 60
        while not workers and time.monotonic() < deadline:
            time.sleep(0.2)
            workers = _pool_workers(driver.pid)
        assert workers, "the pool worker never started"
        driver.send_signal(signal.SIGKILL)
        driver.wait(10)
        deadline = time.monotonic() + 15
        while any(_alive(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not any(_alive(w) for w in workers), "a worker outlived its killed driver"
    finally:
        driver.kill()
        for w in workers:  # without the fix they are orphans: do not leave them sleeping
            if _alive(w):
                os.kill(w, signal.SIGKILL)
