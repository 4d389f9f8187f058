"""A run folder for a trajectory an outside system wrote, scored like a built-in run.

The folder is the built-in one (:mod:`plvo_bench.runs.runner`) less ``matches/``:
``run.json`` and ``metrics.json`` carry ``"external": true`` and ``source`` (file, format,
frame, sha256); ``trajectory.tum`` / ``.kitti`` hold the estimate in the world frame,
``gt.tum`` the GT, ``frames.csv`` one row per sequence frame, ``ape.csv`` the APE series.
The trajectory numbers are computed from ``gt.tum`` and ``trajectory.tum`` read back, as for
a built-in run (:mod:`plvo_bench.eval.external`), so the same poses score the same digits.
``plvo-bench report`` takes the folder like any run; its row is labelled ``[external]``.
"""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

from ..atomic import atomic_open, atomic_path, write_json
from ..dataset import formats
from ..dataset.reader import open_sequence, verify_sequence
from ..dataset.writer import sha256_file
from ..eval import external as ex
from ..eval import trajectory as tr
from ..eval.run_eval import write_ape_csv
from ..provenance import package_versions
from ..vo.methods import MODES
from .runner import PACKAGES, SCHEMA, condition_of, run_fingerprint, sequence_name


def _check_out(out: Path, method: str, seq_dir: Path) -> None:
    """A new or empty folder, or an external run of the same system on the same sequence
    (scored again); never a folder of other files or of a built-in run."""
    if not out.exists() or not any(out.iterdir()):
        return
    f = out / "run.json"
    try:
        old = json.loads(f.read_text()) if f.is_file() else {}
    except (OSError, ValueError):
        old = {}
    if not (isinstance(old, dict) and old.get("external") is True and old.get("method") == method):
        raise ex.ExternalError(f"{out}: not empty and not an external run of {method!r}; choose another --out")
    if old.get("sequence") != str(seq_dir):
        raise ex.ExternalError(f"{out}: holds an external run of {method!r} on {old.get('sequence')}, not {seq_dir}")


def atomic_copy(src: Path, dst: Path) -> None:
    with atomic_path(dst) as tmp:
        shutil.copyfile(src, tmp)


def _write_frames_csv(path: Path, rows: list[dict]) -> None:
    with atomic_open(path) as fh:
        wr = csv.DictWriter(fh, fieldnames=list(rows[0]))
        wr.writeheader()
        for r in rows:
            wr.writerow({k: "" if v is None else v for k, v in r.items()})


def _check_args(fmt: str, frame: str, mode: str, align: str, name: str) -> None:
    for key, v, allowed in (
        ("format", fmt, ex.TRAJ_FORMATS),
        ("frame", frame, ex.FRAMES),
        ("mode", mode, MODES),
        ("align", align, tr.ALIGNMENTS),
    ):
        if v not in allowed:
            raise ex.ExternalError(f"{key}: expected one of {', '.join(allowed)}, got {v!r}")
    if not isinstance(name, str) or not name.strip() or any(c in name for c in "\n\r"):
        raise ex.ExternalError(f"name: expected the system's name on one line, got {name!r}")


def score_external(
    traj_file: str | Path,
    seq_dir: str | Path,
    out: str | Path,
    *,
    name: str = "external",
    fmt: str | None = None,
    frame: str | None = None,
    mode: str = "both",
    align: str = "none",
    verify: bool = True,
) -> Path:
    """Score ``traj_file`` (format ``fmt``: tum / kitti / euroc, guessed from the name when
    None) against the sequence at ``seq_dir`` and write the run folder ``out``.

    ``name`` labels the system's row; ``mode`` is the report column (the features it used);
    ``frame``: world or first (see :mod:`plvo_bench.eval.external`). Returns ``out``."""
    path, out, seq_path = Path(traj_file), Path(out), Path(seq_dir).resolve()
    fmt = fmt or ex.guess_format(path)
    frame = frame or ex.default_frame(fmt)
    _check_args(fmt, frame, mode, align, name)
    seq = open_sequence(seq_path)
    if verify:
        verify_sequence(seq)
    ts, raw = ex.read_trajectory(path, fmt, seq)
    est = ex.to_world(raw, frame, seq.poses_left[0])
    _check_out(out, name, seq_path)
    out.mkdir(parents=True, exist_ok=True)
    source = {"file": str(path.resolve()), "format": fmt, "frame": frame, "sha256": sha256_file(path)}
    meta = {
        "method": name,
        "mode": mode,
        "mask": "none",
        "sequence": str(seq_path),
        "sequence_name": sequence_name(seq_path, seq),
        "condition": condition_of(seq_path, seq),
        "align": align,
        "n_frames": int(len(ts)),
        "vo_wall_s": None,
        "config": {},
        "external": True,
        "source": source,
        "fingerprint": run_fingerprint(seq, name, mode, "none", {"external_sha256": source["sha256"]}),
    }
    write_json(out / "run.json", meta, finite=True)
    if fmt == "tum" and frame == "world":
        # the file itself: re-encoding its quaternions could move the last digit of an RPE
        atomic_copy(path, out / "trajectory.tum")
    else:
        formats.write_tum(out / "trajectory.tum", ts, est)
    formats.write_kitti(out / "trajectory.kitti", est)
    formats.write_tum(out / "gt.tum", seq.timestamps, seq.poses_left)
    ev = ex.evaluate_external(tr.read_tum(out / "gt.tum"), tr.read_tum(out / "trajectory.tum"), seq, align)
    _write_frames_csv(out / "frames.csv", ev.frames)
    write_ape_csv(out / "ape.csv", ev.ape)
    full = {"schema": SCHEMA, **meta, **ev.metrics, "versions": package_versions(PACKAGES, installed_only=True)}
    write_json(out / "metrics.json", full, finite=True)
    return out
