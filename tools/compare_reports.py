"""Did a refactor change any number? Compare two main-job outputs (issue 10's "numbers unchanged").

Not collected by pytest. Compares, for two ``plvo-bench all`` outputs:
- the rendered sequences file by file (manifest checksums);
- ``report.json`` value by value, leaving out what is not a result of the code: timings
  (fps, stage ms, wall seconds), run fingerprints (they hash the code version), file paths,
  and stochastic peers (methods marked ``stochastic``: ORB-SLAM3 differs run to run);
- ``leaderboard.json`` the same way.
Usage::

    python tools/compare_reports.py OLD_DATA_ROOT OLD_REPORT_DIR NEW_DATA_ROOT NEW_REPORT_DIR --out FILE
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from plvo_bench.provenance import provenance
from plvo_bench.vo.methods import is_stochastic

TIMING = {
    "fps",
    "mean_frame_s",
    "vo_wall_s",
    "match",
    "detect",
    "describe",
    "total",
    "pose",
    "stereo",
    "track",
    "wall_s",
    "load_s",
    "pid",
    "median_ms",
    "mean_ms",
    "ms",
    "time_s",
    "s_per_pair",
    "median_s",
}
PATHS = {"dir", "raw_dir", "sequence", "sequences", "path", "json", "run_dir", "out", "date", "created"}
LEFT_OUT = TIMING | PATHS | {"fingerprint", "versions", "package_versions", "machine", "provenance"}


def _method_name(d: dict) -> str | None:
    m = d.get("method")
    m = m.get("name") if isinstance(m, dict) else m
    return m if isinstance(m, str) else None


def _walk(a: Any, b: Any, path: str, out: list[dict]) -> None:
    if isinstance(a, dict) and isinstance(b, dict):
        if is_stochastic(_method_name(a)) or is_stochastic(_method_name(b)):
            return
        for k in sorted(set(a) | set(b), key=str):
            if k in LEFT_OUT or "time" in str(k) or str(k).endswith("_ms") or is_stochastic(str(k)):
                continue  # (a table keyed by method name: a stochastic peer's cell)
            if k not in a or k not in b:
                out.append({"path": f"{path}/{k}", "old": a.get(k, "<absent>"), "new": b.get(k, "<absent>")})
            else:
                _walk(a[k], b[k], f"{path}/{k}", out)
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            _walk(x, y, f"{path}[{i}]", out)
    elif a != b:
        out.append({"path": path, "old": a, "new": b})


def compare_json(old: Path, new: Path) -> dict:
    """Changed values, and keys the new file records that the old one did not (e.g. a
    component's full nested defaults in run.json's config): the latter are no change of a
    result, the former are."""
    diffs: list[dict] = []
    _walk(json.loads(old.read_text()), json.loads(new.read_text()), "", diffs)
    changed = [d for d in diffs if "<absent>" not in (d["old"], d["new"])]
    added = [d for d in diffs if d["old"] == "<absent>"]
    removed = [d for d in diffs if d["new"] == "<absent>"]
    return {
        "old": str(old),
        "new": str(new),
        "n_changed": len(changed),
        "changed": changed[:50],
        "n_newly_recorded": len(added),
        "newly_recorded_examples": added[:8],
        "n_no_longer_recorded": len(removed),
        "no_longer_recorded": removed[:20],
    }


def compare_renders(old_root: Path, new_root: Path) -> dict:
    out = {}
    for m in sorted(old_root.rglob("manifest.json")):
        rel = m.parent.relative_to(old_root)
        n = new_root / rel / "manifest.json"
        a = json.loads(m.read_text())["files"]
        b = json.loads(n.read_text())["files"] if n.is_file() else {}
        out[rel.as_posix()] = {
            "files": len(a),
            "identical": sum(b.get(k) == v for k, v in a.items()),
            "different": sorted(k for k in a if k in b and b[k] != a[k])[:10],
            "missing_in_new": sorted(set(a) - set(b))[:10],
        }
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old_data")
    ap.add_argument("old_report")
    ap.add_argument("new_data")
    ap.add_argument("new_report")
    ap.add_argument("--out", required=True)
    ap.add_argument("--note", default="")
    a = ap.parse_args(argv)
    renders = compare_renders(Path(a.old_data), Path(a.new_data))
    result = {
        "command": " ".join(["python", "tools/compare_reports.py", *(argv or sys.argv[1:])]),
        "note": a.note,
        "left_out": sorted(LEFT_OUT) + ["keys containing 'time' or ending in '_ms'", "stochastic methods' rows"],
        "renders": renders,
        "renders_identical": all(r["identical"] == r["files"] for r in renders.values()),
        "report": compare_json(Path(a.old_report) / "report.json", Path(a.new_report) / "report.json"),
        "leaderboard": compare_json(Path(a.old_report) / "leaderboard.json", Path(a.new_report) / "leaderboard.json"),
    }
    result["provenance"] = provenance()
    Path(a.out).write_text(json.dumps(result, indent=2, default=str) + "\n")
    counts = {f"{k}_{n}": result[k][f"n_{n}"] for k in ("report", "leaderboard") for n in ("changed", "newly_recorded")}
    print(json.dumps({"renders_identical": result["renders_identical"], **counts}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
