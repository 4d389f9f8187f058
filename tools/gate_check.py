"""The nightly gate's own acceptance check (issue 12): accept a baseline, rerun unchanged K
times (every flag is a false alarm), then run with a seeded regression (it must be flagged).

Not collected by pytest (no test_ prefix): every step is the real CLI (``plvo-bench nightly``
and ``plvo-bench baseline accept``) in a subprocess, exactly as a user or CI runs it, on the
suite's cached data. The summary judges every finished run under the gate file as it is when the
summary is written (``baseline compare``: the comparison is a pure function of record, baseline
and rules), and keeps the marks each run got when it ran. Each finished step is recorded in
``--state`` at once (atomically), so a killed check resumes at the step it was in; the
summary goes to ``--json``. Usage::

    python tools/gate_check.py --suite suites/tiny.toml --cache cache --json /tmp/gate_tiny.json
    python tools/gate_check.py --suite suites/nightly.toml --cache cache \\
        --regression "orb+lsd-lbd:point_feature.max_keypoints=500" --json results/gate_check_nightly.json

Null reruns that perturb what does not change a method (issue 23): ``--null-set`` templates, ``{k}``
replaced by the rerun's number, e.g. ``--null-set 'orb+lsd-lbd:pose.ransac_seed={k}'`` (and
``--null-set 'orb+lsd-lbd:tracking.feature_cache="cache/features"'`` so reruns redo only the pose);
``--regression`` may be given several times (seeded trials, each must be flagged); ``--power-json``
runs ``plvo-bench gate power`` over the baseline and the null reruns::

    python tools/gate_check.py --suite suites/nightly.toml --cache cache --methods orb+lsd-lbd --reruns 20 \\
        --null-set 'orb+lsd-lbd:pose.ransac_seed={k}' \\
        --null-set 'orb+lsd-lbd:tracking.feature_cache="cache/features"' \\
        --regression 'orb+lsd-lbd:seeded.effect="seeded-stereo-bias"' \\
        --power-json results/gate_power_nightly.json --json results/gate_check_nightly_nulls.json

The baseline lands in ``--baselines`` (default: a folder next to ``--state``, so a check never
replaces the shipped ``results/baselines``; pass ``--baselines results/baselines`` to ship it).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from plvo_bench.provenance import provenance
from plvo_bench.suites.nightly import DEFAULT_GATE
from plvo_bench.suites.spec import load_suite

CLI = [sys.executable, "-m", "plvo_bench.cli"]
# marks that say "this changed" (the gate's other marks: unchanged / not comparable)
CHANGE_MARKS = ("regressed", "improved", "new failure", "fixed")


def _write_json(path: Path, obj: dict) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(obj, indent=1))
    os.replace(tmp, path)


def _nightly(args, out: Path, extra: list[str]) -> dict:
    """One ``plvo-bench nightly`` run -> its exit code, record path and the gate's marks."""
    cmd = [
        *CLI,
        "nightly",
        args.suite,
        "--cache",
        args.cache,
        "--out",
        str(out),
        "--baselines",
        str(args.baselines),
        "--history",
        str(args.history),
        *(["--methods", *args.methods] if args.methods else []),
        *extra,
    ]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    last = (p.stdout.strip().splitlines() or [""])[-1]
    if p.returncode not in (0, 3) or "record " not in last:
        raise SystemExit(f"nightly failed (exit {p.returncode}): {' '.join(cmd)}\n{p.stderr[-3000:]}")
    record = Path(last.rsplit("record ", 1)[1])
    tally, changed = _tally(json.loads((record.parent / "flags.json").read_text()))
    return {
        "command": " ".join(cmd[2:]),
        "exit_code": p.returncode,
        "wall_s": round(wall, 1),
        "record": str(record),
        "marks": tally,
        "changes": changed,
    }


def _tally(flags: list[dict]) -> tuple[dict[str, int], list[dict]]:
    tally: dict[str, int] = {}
    for f in flags:
        tally[f["mark"]] = tally.get(f["mark"], 0) + 1
    changed = [
        {k: f.get(k) for k in ("method", "condition", "metric", "mark", "baseline_value", "value", "ci_low", "ci_high")}
        for f in flags
        if f["mark"] in CHANGE_MARKS
    ]
    return tally, changed


def _regate(args, work: Path, name: str, run: dict) -> dict:
    """The finished run's record gated again under today's gate file (``baseline compare``):
    the rules may have changed since the run; the runs themselves need not be repeated."""
    out = work / "regate" / name.replace(" ", "_")
    cmd = [*CLI, "baseline", "compare", run["record"], "--baselines", str(args.baselines), "--out", str(out)]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode not in (0, 3):
        raise SystemExit(f"baseline compare failed (exit {p.returncode}): {p.stderr[-2000:]}")
    tally, changed = _tally(json.loads((out / "flags.json").read_text()))
    return {"command": " ".join(cmd[2:]), "exit_code": p.returncode, "marks": tally, "changes": changed}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--suite", required=True)
    ap.add_argument("--cache", default="cache")
    ap.add_argument("--reruns", type=int, default=3, help="unchanged reruns after the baseline")
    ap.add_argument(
        "--regression",
        action="append",
        help="a seeded regression, a nightly --set line: canonical methods.NAME.conf.KEY=VALUE or the shorthand "
        "NAME:KEY=VALUE, checked before any work; repeat for several trials, each one run alone "
        "(default: halve ORB's keypoints)",
    )
    ap.add_argument(
        "--null-set",
        action="append",
        default=[],
        metavar="TEMPLATE",
        help="a --set line of every rerun, '{k}' replaced by the rerun's number 1..K (a null perturbation, "
        "e.g. 'orb+lsd-lbd:pose.ransac_seed={k}'); repeatable",
    )
    ap.add_argument("--power-json", help="also run `plvo-bench gate power` over the baseline and the reruns")
    ap.add_argument("--trials", type=int, default=200, help="gate power: simulated comparisons per effect")
    ap.add_argument("--expect-method", default="orb+lsd-lbd", help="the method the regression must be flagged on")
    ap.add_argument("--work", default="out/gate_check", help="records, state and (default) baselines")
    ap.add_argument("--baselines", help="baselines folder (default: WORK/baselines)")
    ap.add_argument("--json", required=True, help="summary JSON")
    ap.add_argument("--methods", nargs="+", help="nightly --methods: a subset of the suite's methods")
    args = ap.parse_args(argv)
    work = Path(args.work) / (Path(args.suite).stem + ("__" + "_".join(args.methods) if args.methods else ""))
    work.mkdir(parents=True, exist_ok=True)
    args.baselines = Path(args.baselines) if args.baselines else work / "baselines"
    args.history = work / "history.sqlite"
    state_path = work / "state.json"
    state = json.loads(state_path.read_text()) if state_path.is_file() else {"steps": {}}
    steps = state["steps"]

    def step(name: str, fn):
        if name not in steps:
            print(f"gate check: {name} ...", flush=True)
            steps[name] = fn()
            _write_json(state_path, state)
        return steps[name]

    base = step("baseline run", lambda: _nightly(args, work / "records", []))
    step("accept", lambda: _accept(args, base["record"]))
    reruns = [
        step(f"rerun {k + 1}", lambda k=k: _nightly(args, work / "records", _null_sets(args.null_set, k + 1)))
        for k in range(args.reruns)
    ]
    regressions = args.regression or ["orb+lsd-lbd:point_feature.max_keypoints=500"]
    names = [f"seeded regression {i + 1}" for i in range(len(regressions))]
    if len(regressions) == 1:
        names = ["seeded regression"]  # the step name of earlier checks' states
    trials = [
        step(name, lambda r=r: _nightly(args, work / "records", ["--set", r])) for name, r in zip(names, regressions)
    ]
    when_run = sum(len(r["changes"]) for r in reruns)
    # judged under the gate file as it is now; the marks each run got when it ran stay in steps
    regated = {f"rerun {k + 1}": _regate(args, work, f"rerun {k + 1}", r) for k, r in enumerate(reruns)}
    for name, t in zip(names, trials):
        regated[name] = _regate(args, work, name, t)
    reruns, trials = [regated[f"rerun {k + 1}"] for k in range(len(reruns))], [regated[n] for n in names]
    false_alarms = sum(len(r["changes"]) for r in reruns)
    flagged = [_caught(t, args.expect_method) for t in trials]
    seeded = trials[0]
    caught = flagged[0]
    power = _power(args, [base] + [steps[f"rerun {k + 1}"] for k in range(len(reruns))]) if args.power_json else None
    summary = {
        "suite": args.suite,
        "methods": args.methods or "the suite's",
        "gate": "suites/gate.toml",
        "reruns": len(reruns),
        "false_alarms": false_alarms,
        "false_alarms_when_run": when_run,
        "false_alarm_runs": sum(bool(r["changes"]) for r in reruns),
        "regated": regated,
        "null_set": args.null_set,
        "regression": regressions[0] if len(regressions) == 1 else regressions,
        "regression_flagged": bool(caught) and seeded["exit_code"] == 3,
        "regression_flags": caught,
        "trials_flagged": sum(bool(f) and t["exit_code"] == 3 for f, t in zip(flagged, trials)),
        "trials": len(trials),
        "power": power,
        "target_met": false_alarms == 0 and all(bool(f) and t["exit_code"] == 3 for f, t in zip(flagged, trials)),
        "steps": steps,
        "date": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    summary["provenance"] = provenance()
    _write_json(Path(args.json), summary)
    print(
        f"gate check {args.suite}: {false_alarms} false alarms in {len(reruns)} unchanged reruns; seeded "
        f"regression {'FLAGGED' if summary['regression_flagged'] else 'NOT flagged'} "
        f"({len(caught)} regressed marks on {args.expect_method}); written {args.json}"
    )
    return 0 if summary["target_met"] else 1


def _null_sets(templates: list[str], k: int) -> list[str]:
    """The --set lines of null rerun k (templates with '{k}' replaced)."""
    return [a for t in templates for a in ("--set", t.replace("{k}", str(k)))]


def _caught(run: dict, method: str) -> list[dict]:
    return [c for c in run["changes"] if c["mark"] == "regressed" and c["method"].startswith(method)]


def _power(args, runs: list[dict]) -> dict:
    """``plvo-bench gate power`` over the records of the baseline and the null reruns."""
    gate = load_suite(Path(args.suite)).gate_path or DEFAULT_GATE  # the rules the suite is judged by
    runs_rec = [r["record"] for r in runs]
    cmd = [*CLI, "gate", "power", *runs_rec, "--gate", str(gate), "--json", args.power_json]
    cmd += ["--trials", str(args.trials)]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"gate power failed (exit {p.returncode}): {p.stderr[-2000:]}")
    return {"command": " ".join(cmd[2:]), "json": args.power_json, "headline": p.stdout.strip().splitlines()}


def _accept(args, record: str) -> dict:
    cmd = [*CLI, "baseline", "accept", record, "--baselines", str(args.baselines)]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"baseline accept failed: {p.stderr[-2000:]}")
    return {"command": " ".join(cmd[2:]), "baseline": p.stdout.strip()}


if __name__ == "__main__":
    raise SystemExit(main())
