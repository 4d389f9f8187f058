"""Issue 24's hostile-user cases through the real CLI, one subprocess each, counted.

Not collected by pytest (each case has its own regression test under tests/); this script runs
them all the way a user would and writes the tally::

    python tools/fault_check.py --out results/fault_check.json

Per case it records the exit code, whether stderr held a traceback, whether anything was written
outside the case's --out, and whether a record was lost or half-written. The targets: 0
tracebacks, 0 writes outside --out, 0 lost or half-written records.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from plvo_bench.dataset.reader import VERIFY_CACHE
from plvo_bench.provenance import provenance

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "scenarios" / "tiny.toml"
SMOKE = ROOT / "suites" / "smoke.toml"
CLI = [sys.executable, "-m", "plvo_bench.cli"]


def _run(args: list[str], cwd: Path, timeout: float = 600, signal_after: tuple[Path, int] | None = None) -> dict:
    """One CLI call; ``signal_after`` = (file, signal): send it once the file exists."""
    p = subprocess.Popen(CLI + args, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    if signal_after is not None:
        marker, sig = signal_after
        deadline = time.monotonic() + timeout
        while not marker.exists() and p.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        if p.poll() is None:
            p.send_signal(sig)
    out, err = p.communicate(timeout=timeout)
    return {"rc": p.returncode, "traceback": "Traceback" in err, "stderr_tail": err.strip().splitlines()[-1:]}


def _files(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")} if folder.exists() else set()


def _records_ok(out: Path) -> bool:
    """Every nightly record folder holds a whole record.json (none lost or half-written)."""
    for folder in out.rglob("*"):
        if folder.is_dir() and (folder / "flags.json").exists():
            try:
                json.loads((folder / "record.json").read_text())
            except (OSError, ValueError):
                return False
    return True


def cases(w: Path) -> list[tuple[str, list[str], dict]]:
    """(name, argv, options) of each case; ``w`` is the case's own scratch folder."""
    out = w / "out"
    return [
        ("render_sigint", ["render", str(TINY), "--out", str(out), "--conditions", "night"], {"sig": signal.SIGINT}),
        ("render_sigterm", ["render", str(TINY), "--out", str(out), "--conditions", "night"], {"sig": signal.SIGTERM}),
        (
            "all_after_interrupted_night",
            [
                "all",
                str(TINY),
                "--out",
                str(out),
                "--conditions",
                "clear",
                "fog",
                "--frames",
                "3",
                "--methods",
                "orb+lsd-lbd",
            ],
            {"interrupted_night": True},
        ),
        (
            "nightly_corrupt_history",
            [
                "nightly",
                str(SMOKE),
                "--cache",
                str(w / "cache"),
                "--out",
                str(out),
                "--history",
                str(w / "h.sqlite"),
                "--methods",
                "orb",
                "--workers",
                "1",
                "--baselines",
                str(w / "bl"),
            ],
            {"corrupt_history": True},
        ),
        (
            "nightly_link_out_of_out",
            ["nightly", str(SMOKE), "--cache", str(w / "cache"), "--out", str(out)],
            {"link": True},
        ),
        ("export_sold2_link_out_of_out", ["export-sold2", str(w), "--out", str(out)], {"link": True}),
        ("huge_suite", ["suite", "list", str(w / "huge.toml")], {"huge_suite": True}),
        (
            "set_huge_integer",
            ["run", "orb", str(w), "--set", "methods.orb.conf.point_feature.max_keypoints=1" + "0" * 100_000],
            {},
        ),
        (
            "set_deep_brackets",
            ["run", "orb", str(w), "--set", "methods.orb.description=" + "[" * 5000 + "]" * 5000],
            {},
        ),
        (
            "typo_method_in_set",
            [
                "nightly",
                str(SMOKE),
                "--cache",
                str(w / "cache"),
                "--out",
                str(out),
                "--set",
                "orb+lsd-lbdd:point_feature.max_keypoints=10",
            ],
            {},
        ),
    ]


def run_case(name: str, argv: list[str], opt: dict, w: Path) -> dict:
    out, outside = w / "out", w / "outside"
    outside.mkdir(parents=True, exist_ok=True)
    if opt.get("link"):
        out.mkdir(parents=True, exist_ok=True)
        (out / "escape").symlink_to(outside, target_is_directory=True)
    if opt.get("corrupt_history"):
        (w / "h.sqlite").write_bytes(b"not a database" * 64)
    if opt.get("huge_suite"):
        seeds = ", ".join(map(str, range(115_000)))
        (w / "huge.toml").write_text(f'[suite]\nname = "huge"\n[[sequences]]\nscenario = "{TINY}"\nseeds = [{seeds}]\n')
    if opt.get("interrupted_night"):
        marker = out / "tiny" / "night" / "left" / "000000.png"
        _run(["render", str(TINY), "--out", str(out), "--conditions", "night"], w, signal_after=(marker, signal.SIGINT))
    sig = opt.get("sig")
    marker = out / "tiny" / "night" / "left" / "000000.png"
    r = _run(argv, w, signal_after=(marker, sig) if sig else None)
    r["wrote_outside_out"] = bool(_files(outside))
    r["records_whole"] = _records_ok(out)
    # the verification cache (.verified.tmp.json) is a kept cache, not a leftover temporary
    left = [p.name for p in out.rglob(".*tmp*") if p.name != VERIFY_CACHE] if out.exists() else []
    r["temporaries_left"] = sorted(left)
    if sig:  # an interrupted render resumes to completion
        r["resumed_rc"] = _run(["render", str(TINY), "--out", str(out), "--conditions", "night"], w)["rc"]
    return r


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(ROOT / "results" / "fault_check.json"))
    a = ap.parse_args(argv)
    results = {}
    with tempfile.TemporaryDirectory(prefix="plvo-faults-") as tmp:
        for i in range(len(cases(Path(tmp)))):
            w = Path(tmp) / f"case{i}"  # every case in a folder of its own
            w.mkdir()
            name, args, opt = cases(w)[i]
            results[name] = run_case(name, args, opt, w)
            print(name, results[name]["rc"], "traceback" if results[name]["traceback"] else "", flush=True)
    totals = {
        "cases": len(results),
        "tracebacks": sum(r["traceback"] for r in results.values()),
        "writes_outside_out": sum(r["wrote_outside_out"] for r in results.values()),
        "lost_or_half_written_records": sum(not r["records_whole"] for r in results.values()),
        "temporaries_left": sum(bool(r["temporaries_left"]) for r in results.values()),
    }
    summary = {
        "command": " ".join(["python", "tools/fault_check.py", *(argv or sys.argv[1:])]),
        "totals": totals,
        "cases": results,
        "provenance": provenance(),
    }
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    tmp_out = Path(f"{a.out}.tmp")
    tmp_out.write_text(json.dumps(summary, indent=2) + "\n")
    os.replace(tmp_out, a.out)
    print(json.dumps(totals))
    return 0 if not any(v for k, v in totals.items() if k != "cases") else 1


if __name__ == "__main__":
    sys.exit(main())
