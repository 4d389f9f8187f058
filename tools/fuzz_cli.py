"""Fuzzer for hostile and broken input (issue 9); not collected by pytest (no test_ prefix).

Phases, each counted separately:

1. ``load``: N generated scenario files through ``load_scenario`` in-process;
2. ``build``: up to B of the accepted ones through world + drive building
   (``render_job.prepare``) in a worker process, with a per-case timeout (hangs count);
3. ``cli_scenarios``: S generated files through the real CLI (``plvo-bench render FILE
   --frames 2 --quality preview``) in subprocesses; files of this phase have a tiny camera
   so that an accepted one renders in seconds;
4. ``cli_batch``: K generated files (tiny sizes, hostile values as in phase 1) through the
   CLI's ``main()`` (``plvo-bench render FILE --frames 2 --quality preview``, stdout/stderr
   captured, exit code and last stderr line judged as for a subprocess) in long-lived spawned
   worker processes: the interpreter start (~1.5 s) limits phase 3 to hundreds of files.
   Every rendered image is checked for a single value (``silent_constant_image``); the
   per-case log makes an interrupted run resumable;
5. ``cli_datasets``: M corrupted copies of one rendered tiny sequence through
   ``plvo-bench run`` (or ``eval`` of a run made before the corruption).

Outcomes: ``ok`` (accepted / exit 0), ``clean_error`` (a PlvoError / one ``plvo-bench CMD:
error:`` line with a non-zero exit), ``traceback``, ``hang`` (timeout), ``silent_success``
(exit 0 on a corrupted dataset), ``other`` (e.g. killed by a signal). Usage::

    python tools/fuzz_cli.py --scenarios 10000 --builds 100 --cli-scenarios 120 \\
        --datasets 100 --out results/fuzz.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing as mp
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time
import typing
from pathlib import Path
from typing import Any, Callable

from plvo_bench.provenance import provenance

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = sorted((ROOT / "scenarios").glob("*.toml"))
CLI = [sys.executable, "-m", "plvo_bench.cli"]
MAX_EXAMPLES = 8  # failing inputs kept per outcome, for the report

# ----------------------------------------------------------------------------- scenario generator

HOSTILE_NAMES = [
    "../escaped_by_name",
    "/tmp/abs_name",
    "a/b",
    ".",
    "..",
    "",
    " ",
    "x\ny",
    "caf\u00e9",
    "a" * 300,
    "-",
    "..hidden",
    "con",
    "nul\x00",
    "semi;colon",
    "$(touch PWNED)",
]
SAFE_NAMES = ["fz", "fz_a", "v1.2-b", "x"]


def _hostile_number(rng: random.Random, integer: bool) -> Any:
    pool: list[Any] = [0, -1, 1, 2**31, 2**63, -(2**63), 10**30, 8192, 1_000_000_000]
    if not integer:
        pool += [float("nan"), float("inf"), float("-inf"), 1e-300, 1e300, -0.0, 5e-324, 1e9]
    return rng.choice(pool)


def _plausible(rng: random.Random, key: str, tp: Any) -> Any:
    """A value a real scenario might hold: mostly small, so accepted worlds build fast."""
    small = {
        "blocks_x": (1, 3),
        "blocks_y": (1, 3),
        "floors_min": (1, 4),
        "floors_max": (2, 8),
        "parked_cars": (0, 4),
        "moving_cars": (0, 2),
        "pedestrians": (0, 3),
        "signs": (0, 4),
        "frames": (2, 40),
        "turns": (0, 2),
        "stops": (0, 2),
        "start_frame": (0, 5),
        "width": (16, 64),
        "height": (16, 48),
        "spp": (1, 4),
        "preview_spp": (1, 2),
        "max_depth": (1, 8),
        "seed": (0, 10**6),
    }
    floats = {
        "block_size_m": (10, 80),
        "road_width_m": (4, 20),
        "sidewalk_width_m": (0, 6),
        "floor_height_m": (2, 5),
        "lamp_spacing_m": (8, 60),
        "fps": (1, 30),
        "speed_mps": (0.5, 15),
        "stop_duration_s": (0, 4),
        "hfov_deg": (30, 120),
        "baseline_m": (0.05, 1.5),
        "mount_height_m": (0.5, 3),
        "pitch_deg": (-20, 20),
    }
    if tp is bool:
        return rng.random() < 0.5
    if tp is int:
        lo, hi = small.get(key, (0, 10))
        return rng.randint(lo, hi)
    if tp is float:
        if key not in floats and isinstance(DEFAULTS.get(key), float):  # near the default: accepted
            return DEFAULTS[key] * rng.choice([1.0, rng.uniform(0.5, 2.0)])
        lo, hi = floats.get(key, (0.0, 1.0))
        return round(rng.uniform(lo, hi), 3)
    if key == "layout":
        return rng.choice(["grid", "corridor"])
    if key == "variant":
        return rng.choice(["auto", "scalar_rgb"])
    if key == "kind":
        return rng.choice(["clear", "fog", "night", "glare"])
    if key == "recipe":
        return "urban"
    if key == "name":
        return rng.choice(SAFE_NAMES)
    return DEFAULTS.get(key, "")  # other strings are enumerations: their default is valid


def _hostile(rng: random.Random, tp: Any) -> Any:
    r = rng.random()
    if r < 0.5 and tp in (int, float):
        return _hostile_number(rng, tp is int)
    if r < 0.6:
        return rng.choice(HOSTILE_NAMES)
    if r < 0.7:
        return [rng.random(), "x", [1, [2]]]
    if r < 0.8:
        return {"nested": {"x": 1}}
    if r < 0.9:
        return rng.random() < 0.5
    return _hostile_number(rng, rng.random() < 0.5)


def _section_fields() -> dict[str, dict[str, Any]]:
    from plvo_bench import scenario as sc

    out = {}
    for section, cls in (
        ("scenario", sc.ScenarioMeta),
        ("world", sc.WorldSpec),
        ("drive", sc.DriveSpec),
        ("camera", sc.CameraSpec),
        ("render", sc.RenderSpec),
    ):
        out[section] = typing.get_type_hints(cls)
    out["conditions.*"] = typing.get_type_hints(sc.ConditionSpec)
    for cls in (sc.ScenarioMeta, sc.WorldSpec, sc.DriveSpec, sc.CameraSpec, sc.RenderSpec, sc.ConditionSpec):
        DEFAULTS.update(
            {
                f.name: f.default
                for f in dataclasses.fields(cls)
                if isinstance(f.default, (str, float)) and not isinstance(f.default, bool)
            }
        )
    return out


FIELDS: dict[str, dict[str, Any]] = {}
DEFAULTS: dict[str, Any] = {}


def _table(rng: random.Random, hints: dict[str, Any], hostility: float, tiny: bool, section: str) -> dict:
    keys = rng.sample(sorted(hints), k=rng.randint(0, min(len(hints), 6)))
    t: dict[str, Any] = {}
    for k in keys:
        t[k] = _hostile(rng, hints[k]) if rng.random() < hostility else _plausible(rng, k, hints[k])
    if rng.random() < hostility / 4:
        t[rng.choice(["typo_key", "widht", "x y", ""])] = 1
    if tiny and section in TINY_CAPS:  # CLI phases: an accepted file must render in about a second
        for k, hi in TINY_CAPS[section]:
            v = t.get(k)
            if k not in hints:
                continue
            if v is None:
                t[k] = min(hi, 32)  # unset would mean the (full-size) default
            elif type(v) is int and v > hi:
                t[k] = hi  # a large size is valid, only slow: the load/build phases judge it
            # anything else (negative, NaN, a string, a table) stays: hostile input is the point
        t.pop("write_hdr", None)
    return t


# The CLI phases render every accepted file: plausible (non-hostile) sizes there are those of
# scenarios/tiny.toml, or 10000 files would take CPU-days (a 3x3-block town with 8 floors
# costs ~5 s of world, GT and kernel work per condition). Hostile values are drawn for every
# key as in the other phases (only a *valid* large integer is lowered to the cap); full-size
# worlds are exercised by the load and build phases.
TINY_CAPS = {
    "camera": (("width", 64), ("height", 48)),
    "render": (("spp", 2), ("preview_spp", 2), ("max_depth", 4)),
    "world": (
        ("blocks_x", 1),
        ("blocks_y", 1),
        ("floors_min", 2),
        ("floors_max", 3),
        ("parked_cars", 1),
        ("moving_cars", 1),
        ("pedestrians", 1),
        ("signs", 1),
    ),
}


def structured_scenario(rng: random.Random, tiny: bool = False) -> dict:
    if not FIELDS:
        FIELDS.update(_section_fields())
    hostility = rng.choice([0.0, 0.0, 0.05, 0.2, 0.6])
    data: dict[str, Any] = {}
    for section in ("scenario", "world", "drive", "camera", "render"):
        if tiny or rng.random() < 0.8:
            data[section] = _table(rng, FIELDS[section], hostility, tiny, section)
    data.setdefault("scenario", {})["name"] = (
        rng.choice(HOSTILE_NAMES) if rng.random() < hostility else rng.choice(SAFE_NAMES)
    )
    data.setdefault("drive", {}).setdefault("turns", 0)
    data["drive"].setdefault("stops", 0)
    conds = {}
    for _ in range(rng.randint(1, 2 if tiny else 4)):
        name = (
            rng.choice(HOSTILE_NAMES)
            if rng.random() < hostility
            else rng.choice(["clear", "fog", "night", "glare", "c2"])
        )
        conds[name] = _table(rng, FIELDS["conditions.*"], hostility, tiny, "conditions")
        if name not in ("clear", "fog", "night", "glare") and rng.random() > hostility:
            conds[name]["kind"] = rng.choice(["clear", "fog", "night", "glare"])  # so the name itself is judged
    data["conditions"] = conds
    if rng.random() < hostility / 3:
        data[rng.choice(["weather", "Scenario", "x"])] = {"a": 1}
    return data


def _toml_key(k: str) -> str:
    return k if k and all(c.isalnum() or c in "_-" for c in k) and k.isascii() else json.dumps(k)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if v != v:
            return "nan"
        if v in (float("inf"), float("-inf")):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def to_toml(data: dict) -> str:
    lines = []
    for section, table in data.items():
        if section == "conditions" and isinstance(table, dict):
            for name, t in table.items():
                lines.append(f"[conditions.{_toml_key(name)}]")
                lines += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in t.items()]
            continue
        lines.append(f"[{_toml_key(section)}]")
        lines += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def mutated_bytes(rng: random.Random) -> bytes:
    """A shipped scenario with random byte edits, or a pathological file."""
    r = rng.random()
    if r < 0.15:
        return rng.choice(
            [
                b"",
                b"\xff",
                b"\x00" * 64,
                b"x = " + b"[" * 800 + b"]" * 800,
                b"x = " + b"{a = " * 700 + b"1" + b"}" * 700,
                b"[scenario]\nseed = " + b"7" * 5000,
                b'[scenario]\nname = "\xc3\x28"\n',
                os.urandom(rng.randint(1, 400)),
            ]
        )
    data = bytearray(rng.choice(SCENARIOS).read_bytes())
    for _ in range(rng.randint(1, 6)):
        i = rng.randrange(len(data))
        op = rng.random()
        if op < 0.4:
            data[i] = rng.randrange(256)
        elif op < 0.7:
            del data[i : i + rng.randint(1, 20)]
        else:
            data[i:i] = rng.choice([b"nan", b"inf", b"-", b"9" * 30, b"\xff", b"[", b'"', b"../", b"0", b"1e308"])
    return bytes(data)


def random_scenario(rng: random.Random, tiny: bool = False) -> bytes:
    if not tiny and rng.random() < 0.15:
        return mutated_bytes(rng)
    return to_toml(structured_scenario(rng, tiny)).encode("utf-8", "surrogatepass")


# ----------------------------------------------------------------------------- in-process phases


class Tally:
    def __init__(self) -> None:
        self.counts: dict[str, int] = {}
        self.by: dict[str, int] = {}  # a breakdown of the same cases (e.g. by command), not outcomes
        self.examples: dict[str, list] = {}

    def add(self, outcome: str, example: Any = None) -> None:
        self.counts[outcome] = self.counts.get(outcome, 0) + 1
        if outcome not in ("ok", "clean_error") and example is not None:
            ex = self.examples.setdefault(outcome, [])
            if len(ex) < MAX_EXAMPLES:
                ex.append(example)

    def to_dict(self) -> dict:
        return {
            "counts": dict(sorted(self.counts.items())),
            "n": sum(self.counts.values()),
            "breakdown": dict(sorted(self.by.items())),
            "failing_examples": self.examples,
        }


def _classify_exception(e: BaseException) -> str:
    from plvo_bench.errors import PlvoError

    return "clean_error" if isinstance(e, PlvoError) else "traceback"


def load_phase(n: int, rng: random.Random, work: Path) -> tuple[Tally, list[Path]]:
    from plvo_bench.scenario import load_scenario

    tally, accepted = Tally(), []
    for k in range(n):
        p = work / f"s{k:05d}.toml"
        p.write_bytes(random_scenario(rng))
        try:
            load_scenario(p)
        except Exception as e:  # noqa: BLE001  (what we count)
            tally.add(
                _classify_exception(e),
                {
                    "file": p.name,
                    "error": f"{type(e).__name__}: {e}"[:300],
                    "head": p.read_bytes()[:300].decode("utf-8", "replace"),
                },
            )
            continue
        tally.add("ok")
        accepted.append(p)
    return tally, accepted


def _build_one(path: str) -> tuple[str, str]:
    from plvo_bench.jobs.render import prepare
    from plvo_bench.scenario import load_scenario

    try:
        prep = prepare(load_scenario(path))
        return "ok", f"{len(prep.world.objects)} objects, {len(prep.drive)} frames"
    except Exception as e:  # noqa: BLE001
        return _classify_exception(e), f"{type(e).__name__}: {e}"[:300]


def build_phase(files: list[Path], timeout_s: float) -> Tally:
    tally = Tally()
    ctx = mp.get_context("spawn")
    pool = ctx.Pool(1, maxtasksperchild=50)
    for p in files:
        res = pool.apply_async(_build_one, (str(p),))
        try:
            outcome, msg = res.get(timeout=timeout_s)
        except mp.TimeoutError:
            outcome, msg = "hang", f"no result in {timeout_s} s"
            pool.terminate()
            pool = ctx.Pool(1, maxtasksperchild=50)
        except Exception as e:  # noqa: BLE001  (the worker died, e.g. out of memory)
            outcome, msg = "other", f"{type(e).__name__}: {e}"[:300]
            pool.terminate()
            pool = ctx.Pool(1, maxtasksperchild=50)
        tally.add(outcome, {"file": p.name, "detail": msg, "text": p.read_text()[:600]})
    pool.terminate()
    return tally


# ----------------------------------------------------------------------------- CLI phases


def run_cli(args: list[str], timeout_s: float, cwd: Path) -> tuple[str, str]:
    try:
        r = subprocess.run(
            CLI + args,
            capture_output=True,
            text=True,
            timeout=timeout_s,
            cwd=cwd,
            env={**os.environ, "PYTHONWARNINGS": "ignore"},
        )
    except subprocess.TimeoutExpired:
        return "hang", f"timeout {timeout_s} s"
    err = r.stderr.strip()
    if "Traceback (most recent call last)" in r.stderr:
        return "traceback", err[-800:]
    if r.returncode == 0:
        return "ok", r.stdout.strip()[-300:]
    last = err.splitlines()[-1] if err else ""
    if r.returncode > 0 and last.startswith("plvo-bench ") and ": error: " in last:
        return "clean_error", last[:300]
    return "other", f"rc {r.returncode}: {err[-500:]}"


def _escaped(work: Path, out: Path) -> list[str]:
    """Anything a render wrote outside its --out: beside it, at the absolute name, or a
    file the shell-looking name would have made."""
    found = [str(q) for q in work.iterdir() if q.name not in ("in", out.name)]
    found += [str(q) for q in (Path("/tmp/abs_name"), work / "PWNED", ROOT / "PWNED") if q.exists()]
    return found


def cli_scenario_phase(n: int, rng: random.Random, work: Path, timeout_s: float, max_renders: int) -> Tally:
    from plvo_bench.errors import PlvoError
    from plvo_bench.scenario import load_scenario

    tally, renders = Tally(), 0
    inp = work / "in"
    inp.mkdir()
    for k in range(n):
        p = inp / f"c{k:04d}.toml"
        p.write_bytes(random_scenario(rng, tiny=rng.random() < 0.7))
        try:
            load_scenario(p)
            accepted = True
        except (PlvoError, Exception):  # noqa: BLE001  (the CLI is what is judged here)
            accepted = False
        if accepted and renders >= max_renders:
            tally.add("accepted_not_rendered")
            continue
        renders += accepted
        out = work / f"out{k:04d}"
        outcome, msg = run_cli(
            ["render", str(p), "--out", str(out), "--frames", "2", "--quality", "preview"], timeout_s, work
        )
        escaped = _escaped(work, out)
        if escaped:
            outcome, msg = "write_outside_out", str(escaped[:3])
        elif outcome == "ok" and out.is_dir() and _constant_images(out):
            outcome, msg = "silent_constant_image", str(_constant_images(out)[:3])
        tally.add(outcome, {"file": p.name, "detail": msg, "text": p.read_text("utf-8", "replace")[:600]})
        shutil.rmtree(out, ignore_errors=True)
    return tally


# ----------------------------------------------------------------------------- CLI, in-process batches


def _constant_images(out: Path) -> list[str]:
    """Camera images (``<sequence>/<condition>/{left,right}/NNNNNN.png``) with a single value:
    a render that 'succeeded' into a blank frame. GT instance masks (``.../instance/left/``)
    may be constant (a camera that sees one object), so they are not judged."""
    import cv2
    import numpy as np

    bad = []
    for img_path in sorted(out.rglob("*.png")):
        rel = img_path.relative_to(out).parts
        if len(rel) != 4 or rel[2] not in ("left", "right"):
            continue
        img = cv2.imread(str(img_path), cv2.IMREAD_UNCHANGED)
        if img is None or int(np.max(img)) == int(np.min(img)):
            bad.append(str(img_path.relative_to(out)))
    return bad


def _cli_in_process(argv: list[str]) -> tuple[str, str]:
    """``plvo_bench.cli.main(argv)`` as the console script runs it, outcome classified like
    :func:`run_cli`: an exception escaping ``main`` is what a user would see as a traceback."""
    import contextlib
    import io
    import logging
    import traceback

    from plvo_bench import cli

    err = io.StringIO()
    logging.root.handlers.clear()  # main() calls basicConfig: bind its handler to this call's stderr
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            rc = cli.main(argv)
    except SystemExit as e:  # argparse
        rc = e.code if isinstance(e.code, int) else 1
    except Exception:  # noqa: BLE001  (what we count)
        return "traceback", traceback.format_exc()[-800:]
    text = err.getvalue().strip()
    if "Traceback (most recent call last)" in text:
        return "traceback", text[-800:]
    if rc == 0:
        return "ok", ""
    last = text.splitlines()[-1] if text else ""
    if rc > 0 and last.startswith("plvo-bench ") and ": error: " in last:
        return "clean_error", last[:300]
    return "other", f"rc {rc}: {text[-500:]}"


def _batch_worker(conn, work: str) -> None:
    """A long-lived CLI process: one interpreter start for many cases (the start, ~1.5 s,
    is what limited the subprocess phase to hundreds of files)."""
    os.environ["PYTHONWARNINGS"] = "ignore"
    import warnings

    warnings.simplefilter("ignore")
    wdir = Path(work)
    while True:
        job = conn.recv()
        if job is None:
            return
        k, text = job
        inp = wdir / "in"
        shutil.rmtree(inp, ignore_errors=True)
        inp.mkdir(parents=True)
        p = inp / f"b{k:05d}.toml"
        p.write_bytes(text)
        out = wdir / "out"
        outcome, msg = _cli_in_process(["render", str(p), "--out", str(out), "--frames", "2", "--quality", "preview"])
        escaped = [str(q) for q in wdir.iterdir() if q.name not in ("in", "out")]
        escaped += [str(q) for q in (Path("/tmp/abs_name"), ROOT / "PWNED") if q.exists()]
        if escaped:
            outcome, msg = "write_outside_out", str(escaped[:3])
        elif outcome == "ok":
            blank = _constant_images(out) if out.is_dir() else []
            if blank:
                outcome, msg = "silent_constant_image", str(blank[:3])
        shutil.rmtree(out, ignore_errors=True)
        conn.send((outcome, msg))


class _Worker:
    def __init__(self, ctx, work: Path) -> None:
        work.mkdir(parents=True, exist_ok=True)
        self.work = work
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_batch_worker, args=(child, str(work)), daemon=True)
        self.proc.start()
        self.done = 0

    def stop(self, kill: bool = False) -> None:
        if kill:
            self.proc.kill()
        else:
            try:
                self.conn.send(None)
            except OSError:
                pass
        self.proc.join(10)
        if self.proc.is_alive():
            self.proc.kill()
        shutil.rmtree(self.work, ignore_errors=True)


def _read_log(log: Path, header: dict) -> dict[int, tuple[str, str]]:
    """Finished cases of an interrupted run with the same header (seed, count, code)."""
    done: dict[int, tuple[str, str]] = {}
    try:
        lines = log.read_text().splitlines()
    except OSError:
        return done
    if not lines or json.loads(lines[0]) != header:
        return done
    for line in lines[1:]:
        try:
            rec = json.loads(line)
        except ValueError:  # a line cut by the kill: that case runs again
            continue
        done[rec["k"]] = (rec["outcome"], rec["detail"])
    return done


def cli_batch_phase(
    n: int, seed: int, work: Path, timeout_s: float, workers: int, log: Path, recycle: int = 150
) -> Tally:
    """N generated tiny-camera scenario files through ``plvo-bench render`` (the CLI's
    ``main``) in ``workers`` spawned long-lived processes; a case past ``timeout_s`` is a hang
    (its worker is killed and replaced), a worker that dies is ``other``. Each finished case
    is appended to ``log``: a rerun with the same seed, count and code resumes from it."""
    from tqdm import tqdm

    if n <= 0:
        return Tally()
    ctx = mp.get_context("spawn")  # never fork after drjit/mitsuba are imported
    rng = random.Random(f"cli-batch-{seed}")  # its own stream: resumable without the other phases
    texts = [random_scenario(rng, tiny=True) for _ in range(n)]  # drawn up front: scheduling-independent
    header = {"seed": seed, "n": n, "code": _code_under_test()}
    done = _read_log(log, header)
    tally = Tally()
    for k, (outcome, msg) in sorted(done.items()):
        tally.add(outcome, {"case": k, "detail": msg, "text": texts[k].decode("utf-8", "replace")[:600]})
    if not done:
        log.parent.mkdir(parents=True, exist_ok=True)
        log.write_text(json.dumps(header) + "\n")
    logf = log.open("a")
    queue = [k for k in range(n) if k not in done][::-1]
    pool: list[_Worker] = []
    busy: dict[int, tuple[int, float]] = {}
    bar = tqdm(total=n, initial=len(done), desc="cli batch", unit="file", file=sys.stderr)
    try:
        while queue or busy:
            while queue and len(pool) < workers:
                pool.append(_Worker(ctx, work / f"w{len(pool)}_{len(queue)}"))
            for j, w in enumerate(pool):
                if j not in busy and queue:
                    k = queue.pop()
                    w.conn.send((k, texts[k]))
                    busy[j] = (k, time.monotonic())
            for j, w in list(enumerate(pool)):
                if j not in busy:
                    continue
                k, t0 = busy[j]
                outcome = msg = None
                if w.conn.poll(0.05):
                    try:
                        outcome, msg = w.conn.recv()
                    except (EOFError, OSError):
                        outcome, msg = "other", f"worker died (exit {w.proc.exitcode})"
                elif not w.proc.is_alive():
                    outcome, msg = "other", f"worker died (exit {w.proc.exitcode})"
                elif time.monotonic() - t0 > timeout_s:
                    outcome, msg = "hang", f"no result in {timeout_s} s"
                if outcome is None:
                    continue
                del busy[j]
                tally.add(outcome, {"case": k, "detail": msg, "text": texts[k].decode("utf-8", "replace")[:600]})
                logf.write(json.dumps({"k": k, "outcome": outcome, "detail": msg}) + "\n")
                logf.flush()
                bar.update(1)
                w.done += 1
                if outcome in ("hang", "other") or w.done >= recycle:  # fresh interpreter: bounded memory
                    w.stop(kill=outcome in ("hang", "other"))
                    pool[j] = _Worker(ctx, work / f"w{j}_{len(queue)}_{k}")
    finally:
        bar.close()
        logf.close()
        for w in pool:
            w.stop()
    return tally


# ----------------------------------------------------------------------------- corrupted datasets


def _flip_byte(p: Path, rng: random.Random) -> None:
    b = bytearray(p.read_bytes())
    i = rng.randrange(len(b))
    b[i] ^= 1 << rng.randrange(8)
    p.write_bytes(bytes(b))


def _truncate(p: Path, rng: random.Random) -> None:
    b = p.read_bytes()
    p.write_bytes(b[: rng.randrange(max(1, len(b)))])


def _json_edit(p: Path, rng: random.Random) -> None:
    d = json.loads(p.read_text())
    choice = rng.random()
    if choice < 0.3:
        p.write_text(json.dumps(rng.choice([[1, 2], "x", 3, None])))
    elif choice < 0.6 and p.name == "calib.json":
        d["intrinsics"][rng.choice(["fx", "fy", "cx", "cy", "width", "height"])] = rng.choice(
            [float("nan"), float("inf"), 96.7, -1, 0, "x", 1e9]
        )
        p.write_text(json.dumps(d))
    elif choice < 0.6 and p.name == "manifest.json":
        rel = rng.choice(sorted(d["files"]))
        d["files"][rel] = rng.choice(["0" * 64, None, 3]) if rng.random() < 0.7 else d["files"].pop(rel) and d["files"]
        d["files"][rng.choice(["../../etc/passwd", "/etc/hostname", "left/999999.png"])] = "0" * 64
        p.write_text(json.dumps(d))
    else:
        p.write_bytes(p.read_bytes()[:-3] + b"\xff\xfe")


CORRUPTIONS: dict[str, Callable[[Path, random.Random], None]] = {
    "flip_byte": _flip_byte,
    "truncate": _truncate,
    "delete": lambda p, r: p.unlink(),
    "empty": lambda p, r: p.write_bytes(b""),
    "non_utf8": lambda p, r: p.write_bytes(p.read_bytes() + b"\xff\xfe"),
    "json_edit": _json_edit,
}


def _corrupt(seq: Path, rng: random.Random) -> str:
    files = sorted(q for q in seq.rglob("*") if q.is_file() and not q.name.startswith("."))
    r = rng.random()
    if r < 0.08:  # swap two images of the same size: only checksums can tell
        a, b = seq / "left" / "000000.png", seq / "left" / "000001.png"
        ta, tb = a.read_bytes(), b.read_bytes()
        a.write_bytes(tb)
        b.write_bytes(ta)
        return "swap_images"
    if r < 0.14:  # JPEG bytes saved as .png
        import cv2
        import numpy as np

        img = cv2.imdecode(np.frombuffer((seq / "left" / "000000.png").read_bytes(), np.uint8), cv2.IMREAD_UNCHANGED)
        (seq / "left" / "000000.png").write_bytes(cv2.imencode(".jpg", img)[1].tobytes())
        return "jpeg_as_png"
    if r < 0.2:  # 0-frame sequence
        for n in ("times.txt", "poses_left.tum", "poses_right.tum"):
            (seq / n).write_text("")
        return "zero_frames"
    if r < 0.26:  # an extra file the manifest does not list
        (seq / "left" / "000099.png").write_bytes((seq / "left" / "000000.png").read_bytes())
        return "extra_file"
    if r < 0.32:
        target = rng.choice([seq / "calib.json", seq / "manifest.json", seq / "instances.json"])
        _json_edit(target, rng)
        return f"json_edit:{target.name}"
    kind = rng.choice(sorted(CORRUPTIONS))
    target = rng.choice(files)
    if kind == "json_edit" and target.suffix != ".json":
        kind = "flip_byte"
    CORRUPTIONS[kind](target, rng)
    return f"{kind}:{target.relative_to(seq).as_posix()}"


def make_base_dataset(work: Path) -> tuple[Path, Path, str]:
    """One tiny rendered sequence (2 frames, clear) and a run dir made on it."""
    base = work / "base"
    outcome, msg = run_cli(
        [
            "render",
            str(ROOT / "scenarios" / "tiny.toml"),
            "--out",
            str(base),
            "--frames",
            "2",
            "--conditions",
            "clear",
            "--quality",
            "preview",
        ],
        600,
        work,
    )
    if outcome != "ok":
        raise SystemExit(f"cannot render the base dataset: {outcome}: {msg}")
    seq = base / "tiny" / "clear"
    run = work / "base_run"
    outcome, msg = run_cli(["run", "orb", str(seq), "--mode", "points", "--out", str(run)], 600, work)
    if outcome != "ok":
        raise SystemExit(f"cannot run on the base dataset: {outcome}: {msg}")
    return seq, run, "rendered scenarios/tiny.toml --frames 2 --conditions clear --quality preview"


def dataset_phase(m: int, rng: random.Random, work: Path, timeout_s: float) -> Tally:
    tally = Tally()
    if m <= 0:
        return tally
    seq0, run0, how = make_base_dataset(work)
    tally.examples["base"] = [how]
    for k in range(m):
        case = work / f"d{k:04d}"
        seq = case / "tiny" / "clear"
        shutil.copytree(seq0, seq)
        what = _corrupt(seq, rng)
        if rng.random() < 0.25:  # eval of a run made before the corruption
            run = case / "run"
            shutil.copytree(run0, run)
            meta = json.loads((run / "run.json").read_text())
            meta["sequence"] = str(seq.resolve())
            (run / "run.json").write_text(json.dumps(meta))
            cmd = ["eval", str(run)]
        else:
            cmd = ["run", "orb", str(seq), "--mode", "points", "--out", str(case / "run")]
        outcome, msg = run_cli(cmd, timeout_s, work)
        if outcome == "ok":
            outcome = "silent_success"  # every corruption above changes checked content
        tally.add(outcome, {"case": what, "command": cmd[0], "detail": msg})
        for key in (f"command:{cmd[0]}", f"corruption:{what.split(':')[0]}"):
            tally.by[key] = tally.by.get(key, 0) + 1
        shutil.rmtree(case, ignore_errors=True)
    return tally


# ----------------------------------------------------------------------------- main


def _code_under_test() -> dict:
    """Which plvo_bench was fuzzed (a PYTHONPATH checkout may stand in for the repo's)."""
    import plvo_bench

    src = Path(plvo_bench.__file__).resolve().parents[1]
    git = ["git", "-C", str(src)]
    try:
        rev = subprocess.run(git + ["rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
        dirty = bool(
            subprocess.run(
                git + ["status", "--porcelain", "--", "plvo_bench"], capture_output=True, text=True
            ).stdout.strip()
        )
    except OSError:
        rev, dirty = None, None
    return {"package_dir": str(src), "commit": rev or None, "dirty": dirty}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", type=int, default=10000)
    ap.add_argument("--builds", type=int, default=100)
    ap.add_argument("--cli-scenarios", type=int, default=120)
    ap.add_argument("--max-renders", type=int, default=15)
    ap.add_argument(
        "--cli-batch",
        type=int,
        default=0,
        help="generated files through the CLI's main() in long-lived worker processes",
    )
    ap.add_argument("--workers", type=int, default=2, help="processes of the --cli-batch phase")
    ap.add_argument(
        "--batch-log",
        default=None,
        help="per-case log of --cli-batch (default OUT.batch.jsonl): a rerun resumes from it",
    )
    ap.add_argument("--datasets", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--timeout", type=float, default=120.0, help="per CLI call / world build (s)")
    ap.add_argument("--out", default=str(ROOT / "results" / "fuzz.json"))
    a = ap.parse_args(argv)
    rng = random.Random(a.seed)
    result: dict[str, Any] = {
        "command": " ".join(["python", "tools/fuzz_cli.py", *(argv or sys.argv[1:])]),
        "seed": a.seed,
        "code": _code_under_test(),
    }
    with tempfile.TemporaryDirectory(prefix="plvo_fuzz_") as tmp:
        work = Path(tmp) / "work"
        work.mkdir()
        phases: list[tuple[str, Callable[[], Tally]]] = []
        t0 = time.perf_counter()
        load, accepted = load_phase(a.scenarios, rng, work)
        result["load"] = {**load.to_dict(), "wall_s": round(time.perf_counter() - t0, 1)}
        sample = rng.sample(accepted, min(a.builds, len(accepted)))
        phases += [
            ("build", lambda: build_phase(sample, a.timeout)),
            ("cli_scenarios", lambda: cli_scenario_phase(a.cli_scenarios, rng, work / "cli", a.timeout, a.max_renders)),
            (
                "cli_batch",
                lambda: cli_batch_phase(
                    a.cli_batch,
                    a.seed,
                    work / "batch",
                    a.timeout,
                    a.workers,
                    Path(a.batch_log or f"{a.out}.batch.jsonl"),
                ),
            ),
            ("cli_datasets", lambda: dataset_phase(a.datasets, rng, work / "ds", a.timeout)),
        ]
        (work / "cli").mkdir()
        (work / "ds").mkdir()
        for name, fn in phases:
            t0 = time.perf_counter()
            result[name] = {**fn().to_dict(), "wall_s": round(time.perf_counter() - t0, 1)}
            print(name, json.dumps(result[name]["counts"]), flush=True)
    bad = ("traceback", "hang", "silent_success", "silent_constant_image", "other", "write_outside_out")
    phases_run = ("load", "build", "cli_scenarios", "cli_batch", "cli_datasets")
    result["totals"] = {b: sum(result[p]["counts"].get(b, 0) for p in phases_run) for b in bad}
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    tmp_out = Path(f"{a.out}.tmp")
    result["provenance"] = provenance()
    tmp_out.write_text(json.dumps(result, indent=2, default=str) + "\n")
    tmp_out.replace(a.out)  # atomic: an interrupted fuzz never leaves half a report
    print(json.dumps(result["totals"]))
    return 1 if any(result["totals"].values()) else 0


if __name__ == "__main__":
    sys.exit(main())
