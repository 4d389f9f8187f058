"""Mark every result file that predates provenance as such, honestly.

Each ``results/**/*.json`` (gate baselines in ``results/baselines/`` excepted: they are
nightly records whose own ``git_commit`` / ``machine`` / ``created`` say where they came from,
and the gate reads them) that has no ``provenance`` key gets

    "provenance": "unknown: produced before provenance was recorded"

as its last key. No commit is ever filled in: the next run of the command that produced a
file writes its real provenance (``plvo_bench.provenance.write_result``). The rest of each
file stays byte for byte as it was: the file is re-serialised with the indent it had (and
its final newline or not) only after checking that this reproduces the original exactly;
a file that would not is reported and left alone.

    python tools/mark_unknown_provenance.py [--results results] [--check]

``--check`` changes nothing and exits 1 when a file still lacks the key.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the checkout's plvo_bench, not whichever one is installed

from plvo_bench.atomic import write_text  # noqa: E402
from plvo_bench.provenance import UNKNOWN_PROVENANCE  # noqa: E402

SKIP_DIRS = ("baselines",)


def result_files(results: Path) -> list[Path]:
    """The result JSON files under ``results`` (sorted), gate baselines left out."""
    return sorted(p for p in results.rglob("*.json") if p.relative_to(results).parts[0] not in SKIP_DIRS)


def _indent(text: str) -> int | None:
    """The indent width of a ``json.dumps(..., indent=N)`` file; None for a one-line file."""
    lines = text.split("\n", 2)
    if len(lines) < 2 or not lines[1].strip():
        return None
    return len(lines[1]) - len(lines[1].lstrip(" "))


def _dump(data: object, indent: int | None, newline: bool) -> str:
    return json.dumps(data, indent=indent) + ("\n" if newline else "")


def marked(text: str) -> str | None:
    """``text`` with the unknown-provenance key added, formatted as before; None when the
    file already has a provenance key. Raises ValueError when the file is not a JSON object
    or its formatting cannot be reproduced."""
    data = json.loads(text)
    if not isinstance(data, dict):
        raise ValueError(f"a JSON {type(data).__name__}, not an object")
    if "provenance" in data:
        return None
    indent, newline = _indent(text), text.endswith("\n")
    if _dump(data, indent, newline) != text:
        raise ValueError(f"re-serialising with indent {indent} would change other bytes than the new key")
    data["provenance"] = UNKNOWN_PROVENANCE
    return _dump(data, indent, newline)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--results", type=Path, default=ROOT / "results")
    ap.add_argument("--check", action="store_true", help="change nothing; exit 1 if a file lacks the key")
    args = ap.parse_args(argv)
    missing, failed = [], []
    for p in result_files(args.results):
        try:
            new = marked(p.read_text(encoding="utf-8"))
        except ValueError as e:
            failed.append(f"{p}: {e}")
            continue
        if new is None:
            continue
        missing.append(p)
        if not args.check:
            write_text(p, new)  # atomic: an interrupted run leaves each file old or new
    verb = "lacks a provenance key" if args.check else "marked unknown provenance"
    for p in missing:
        print(f"{p}: {verb}")
    for f in failed:
        print(f"left alone: {f}", file=sys.stderr)
    return 1 if failed or (args.check and missing) else 0


if __name__ == "__main__":
    raise SystemExit(main())
