"""kill -9 a render at random moments, resume it, compare with an uninterrupted render (issue 9).

Not collected by pytest (no test_ prefix): each trial renders the tiny scenario through the
real CLI (``plvo-bench render``) in a subprocess, SIGKILLs it after a random delay (one or
more times), reruns it to completion and then requires every file to be byte-identical to
a reference render of the same scenario, and no temporary of an atomic write to be left.
``.verified.tmp.json`` caches are not part of a render. Usage::

    python tools/kill_resume.py --trials 8 --out results/kill_resume.json
    python tools/kill_resume.py --target suite --trials 6 --out results/kill_resume_suite.json
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from plvo_bench.dataset.cache import cache_digest
from plvo_bench.dataset.layout import is_tmp
from plvo_bench.dataset.reader import VERIFY_CACHE
from plvo_bench.provenance import provenance

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "plvo_bench.cli"]
SCENARIO = ROOT / "scenarios" / "tiny.toml"
ARGS = ["--frames", "4", "--quality", "preview"]


def _render(out: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*CLI, "render", str(SCENARIO), "--out", str(out), *ARGS], capture_output=True, text=True, timeout=timeout
    )


def _digest(root: Path) -> dict[str, str]:
    return {
        p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file() and not p.name.startswith(".")
    }


def _leftovers(root: Path) -> list[str]:
    return [str(p.relative_to(root)) for p in root.rglob("*") if is_tmp(p) and p.name != VERIFY_CACHE]


def trial(work: Path, ref: dict[str, str], rng: random.Random, full_s: float) -> dict:
    out = work / "out"
    shutil.rmtree(out, ignore_errors=True)
    kills = []
    for _ in range(rng.randint(1, 3)):
        delay = rng.uniform(0.3, full_s)
        proc = subprocess.Popen(
            [*CLI, "render", str(SCENARIO), "--out", str(out), *ARGS],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        time.sleep(delay)
        finished = proc.poll() is not None
        proc.kill()  # SIGKILL: no handler runs, no cleanup
        proc.wait()
        files = len(_digest(out)) if out.is_dir() else 0
        kills.append({"after_s": round(delay, 2), "already_finished": finished, "files_at_kill": files})
    r = _render(out)
    got = _digest(out)
    differ = sorted(k for k in set(ref) | set(got) if ref.get(k) != got.get(k))
    return {
        "kills": kills,
        "resume_rc": r.returncode,
        "files": len(got),
        "differing_files": differ[:20],
        "n_differing": len(differ),
        "leftover_temporaries": _leftovers(out),
        "ok": r.returncode == 0 and not differ and not _leftovers(out),
    }


# ----------------------------------------------------------------------------- suite driver + workers

SUITE = ROOT / "suites" / "tiny.toml"
SUITE_FRAMES = 10  # the tiny suite's 3 frames render in less time than the processes take to start
_SUITE_FILE: list[Path] = []  # the longer copy of the tiny suite, written once per run


def _suite_file(work: Path) -> Path:
    if not _SUITE_FILE:
        p = work / "suite.toml"
        text = SUITE.read_text().replace("frames = 3", f"frames = {SUITE_FRAMES}")
        p.write_text(text.replace('"../scenarios/', f'"{ROOT}/scenarios/'))
        _SUITE_FILE.append(p)
    return _SUITE_FILE[0]


def _suite_cmd(cache: Path) -> list[str]:
    return [*CLI, "suite", "render", str(_suite_file(cache.parent)), "--cache", str(cache), "--workers", "2"]


def _frames(cache: Path) -> dict[str, int]:
    """Finished frames (their right image is written last) and when they were written."""
    return {str(p): p.stat().st_mtime_ns for p in cache.rglob("right/*.png") if not p.name.startswith(".")}


def suite_trial(work: Path, ref: dict[str, str], rng: random.Random, full_s: float) -> dict:
    """SIGKILL the whole process group of ``suite render`` (the driver and its spawned
    workers) at random moments, rerun it: same bytes as an uninterrupted render, and no
    frame finished before a kill written again."""
    cache = work / "cache"
    shutil.rmtree(cache, ignore_errors=True)
    kills, finished = [], {}
    for _ in range(rng.randint(1, 3)):
        delay = rng.uniform(0.5, full_s)
        proc = subprocess.Popen(
            _suite_cmd(cache), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
        )
        time.sleep(delay)
        done = proc.poll() is not None
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # driver and workers at once, no handler runs
        except ProcessLookupError:
            pass
        proc.wait()
        finished = _frames(cache) if cache.is_dir() else {}
        kills.append({"after_s": round(delay, 2), "already_finished": done, "frames_at_kill": len(finished)})
    r = subprocess.run(_suite_cmd(cache), capture_output=True, text=True, timeout=900)
    got = cache_digest(cache)
    differ = sorted(k for k in set(ref) | set(got) if ref.get(k) != got.get(k))
    after = _frames(cache)
    rewritten = sorted(p for p, t in finished.items() if after.get(p) != t)
    return {
        "kills": kills,
        "resume_rc": r.returncode,
        "files": len(got),
        "n_differing": len(differ),
        "differing_files": differ[:20],
        "frames_rewritten": rewritten[:20],
        "leftover_temporaries": _leftovers(cache),
        "ok": r.returncode == 0 and not differ and not rewritten and not _leftovers(cache),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--target",
        choices=["render", "suite"],
        default="render",
        help="render: 'plvo-bench render' of scenarios/tiny.toml; suite: 'suite render' of "
        "suites/tiny.toml with 2 workers, the whole process group killed",
    )
    ap.add_argument("--out", default=str(ROOT / "results" / "kill_resume.json"))
    a = ap.parse_args(argv)
    rng = random.Random(a.seed)
    with tempfile.TemporaryDirectory(prefix="plvo_kill_") as tmp:
        work = Path(tmp)
        t0 = time.perf_counter()
        if a.target == "render":
            r = _render(work / "ref")
        else:
            r = subprocess.run(_suite_cmd(work / "ref"), capture_output=True, text=True, timeout=900)
        if r.returncode != 0:
            raise SystemExit(f"reference render failed: {r.stderr[-500:]}")
        full_s = time.perf_counter() - t0
        ref = _digest(work / "ref") if a.target == "render" else cache_digest(work / "ref")
        run_trial = trial if a.target == "render" else suite_trial
        trials = []
        for k in range(a.trials):
            t = run_trial(work, ref, rng, full_s)
            trials.append(t)
            print(
                f"trial {k}: {'ok' if t['ok'] else 'FAILED'} kills={[x['after_s'] for x in t['kills']]} "
                f"differing={t['n_differing']} leftovers={len(t['leftover_temporaries'])}",
                flush=True,
            )
    result = {
        "command": " ".join(["python", "tools/kill_resume.py", *(argv or sys.argv[1:])]),
        "seed": a.seed,
        "target": a.target,
        "input": str((SCENARIO if a.target == "render" else SUITE).relative_to(ROOT)),
        "command_killed": " ".join(["plvo-bench", "render", "SCENARIO", "--out", "OUT", *ARGS])
        if a.target == "render"
        else f"plvo-bench suite render SUITE({SUITE_FRAMES} frames) --cache CACHE --workers 2 (process group)",
        "reference_render_s": round(full_s, 1),
        "reference_files": len(ref),
        "trials": trials,
        "kills": sum(len(t["kills"]) for t in trials),
        "kills_mid_render": sum(not k["already_finished"] for t in trials for k in t["kills"]),
        "failed_trials": sum(not t["ok"] for t in trials),
    }
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp_out = out.with_name(f".{out.name}.tmp")
    result["provenance"] = provenance()
    tmp_out.write_text(json.dumps(result, indent=2) + "\n")
    tmp_out.replace(out)
    print(json.dumps({k: result[k] for k in ("kills", "kills_mid_render", "failed_trials")}))
    return 1 if result["failed_trials"] else 0


if __name__ == "__main__":
    sys.exit(main())
