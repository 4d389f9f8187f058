"""How wide are a suite's CIs for the "can it see a 20 % ATE change" question (issue 11)?

Not collected by pytest (no test_ prefix). On every cached drive of one condition of a suite,
runs a method through the real CLI (``plvo-bench run``) twice per mode: as configured, and with
a ``--set`` override that changes it for real (default: ORB's keypoints halved, the nightly
gate's seeded regression). Reports, per mode:

- the unpaired CI of the mean ATE RMSE over drives, as +-% of the mean (what two separate
  suite reports can tell apart);
- the paired CI of the per-drive relative change mean(ATE_set / ATE - 1) (what ``suite run
  --compare`` and the nightly gate see); a real change does not hit every drive alike, so
  its width is the spread of the effect over drives, not run-to-run noise (the classical VO
  is deterministic).

Every run lands in ``--work`` and a finished one is not run again (resumable). Usage::

    python tools/ci_width_check.py --suite suites/nightly.toml --cache cache --condition clear \\
        --json results/ci_width_nightly.json
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from plvo_bench.dataset.cache import entry_label
from plvo_bench.eval.stats import bootstrap_ci
from plvo_bench.provenance import provenance
from plvo_bench.suites.cache import suite_sequences

CLI = [sys.executable, "-m", "plvo_bench.cli"]


def _ate(run_dir: Path) -> float:
    m = json.loads((run_dir / "metrics.json").read_text())
    return float(m["trajectory"]["ate"]["rmse"])


def _run(method: str, seq: Path, mode: str, out: Path, extra: list[str]) -> float:
    if not (out / "metrics.json").is_file():
        cmd = [*CLI, "run", method, str(seq), "--mode", mode, "--mask", "gt", "--out", str(out), *extra]
        p = subprocess.run(cmd, capture_output=True, text=True)
        if p.returncode != 0:
            raise SystemExit(f"run failed (exit {p.returncode}): {' '.join(cmd)}\n{p.stderr[-2000:]}")
    return _ate(out)


def _ci(ci) -> dict:
    return {"mean": ci.mean, "low": ci.lo, "high": ci.hi, "n": ci.n}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--suite", required=True)
    ap.add_argument("--cache", default="cache")
    ap.add_argument("--condition", default="clear")
    ap.add_argument("--method", default="orb+lsd-lbd")
    ap.add_argument("--modes", nargs="+", default=["points", "both"])
    ap.add_argument("--set", default='methods."orb+lsd-lbd".conf.point_feature.max_keypoints=500')
    ap.add_argument("--work", default="out/ci_width")
    ap.add_argument("--json", required=True)
    args = ap.parse_args(argv)
    wanted = f"/{args.condition}"
    seqs = [p for p in suite_sequences(args.suite, args.cache, "eval") if (entry_label(p) or "").endswith(wanted)]
    if len(seqs) < 2:
        raise SystemExit(f"{args.suite}: {len(seqs)} cached eval drives in condition {args.condition!r}; a CI needs 2+")
    work = Path(args.work) / Path(args.suite).stem / args.condition
    summary: dict = {"suite": args.suite, "condition": args.condition, "method": args.method, "set": args.set}
    for mode in args.modes:
        rows = []
        for k, seq in enumerate(seqs, 1):
            name = entry_label(seq).split("/")[0]
            print(f"ci width: {mode} {k}/{len(seqs)} {name}", flush=True)
            base = _run(args.method, seq, mode, work / "base" / name / mode, [])
            changed = _run(args.method, seq, mode, work / "set" / name / mode, ["--set", args.set])
            rows.append({"drive": name, "ate": base, "ate_set": changed, "relative": changed / base - 1.0})
        ates = np.array([r["ate"] for r in rows])
        unpaired = bootstrap_ci(ates)
        paired = bootstrap_ci(np.array([r["relative"] for r in rows]))
        summary[mode] = {
            "drives": rows,
            "ate_mean": _ci(unpaired),
            "ate_ci_halfwidth_pct": 50.0 * (unpaired.hi - unpaired.lo) / unpaired.mean,
            "paired_relative_change": _ci(paired),
            "paired_halfwidth_pct": 50.0 * (paired.hi - paired.lo),
            # a change of +-20 % on average is significant when the CI half-width is below 20 %
            "sees_20pct": bool(paired.hi - paired.lo < 0.4),
        }
        s = summary[mode]
        print(
            f"{args.method}/{mode} {args.condition}, {len(rows)} drives: ATE {unpaired.mean:.3f} m "
            f"[{unpaired.lo:.3f}, {unpaired.hi:.3f}] (+-{s['ate_ci_halfwidth_pct']:.0f} %); "
            f"paired change under {args.set}: {paired.mean:+.1%} [{paired.lo:+.1%}, {paired.hi:+.1%}]"
        )
    tmp = Path(args.json).with_name(f".{Path(args.json).name}.tmp")
    summary["provenance"] = provenance()
    tmp.write_text(json.dumps(summary, indent=1))
    os.replace(tmp, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
