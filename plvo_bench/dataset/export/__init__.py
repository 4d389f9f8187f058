"""Exports that VO tools read directly: EuRoC / ASL, KITTI odometry, ROS 2 bags (sqlite3, MCAP).

``export_sequence(seq_dir, out, fmt)`` writes a rendered sequence (images, calibration, GT,
and for EuRoC and the bags a simulated IMU, see :mod:`plvo_bench.world.imu`);
``export_run(run_dir, out, fmt)`` writes a run's estimated and GT trajectories;
``export_path`` picks one by what the folder holds. Each format is one module; the frame
conventions are those of :mod:`plvo_bench.conventions` (body = cam0 = left camera, world z up).
``out`` must be new or an empty folder; it appears complete or not at all.
"""

from __future__ import annotations

from pathlib import Path

from ...atomic import write_json
from ...provenance import provenance
from . import bag, euroc, kitti
from .common import ExportError, ExportOptions, open_checked, sequence_imu, staged_output
from .trajectory import export_run as _export_run

FORMATS = ("euroc", "kitti", "rosbag2", "mcap")
WITH_IMU = ("euroc", "rosbag2", "mcap")
INFO = "export.json"  # beside the files of the directory formats (bags keep it in custom_data)


def _check_format(fmt: str) -> None:
    if fmt not in FORMATS:
        raise ExportError(f"format: expected one of {', '.join(FORMATS)}, got {fmt!r}")


def export_sequence(
    seq_dir: str | Path, out: str | Path, fmt: str, opts: ExportOptions | None = None, *, verify: bool = True
) -> Path:
    """Write the sequence at ``seq_dir`` in format ``fmt`` to ``out``; returns ``out``."""
    _check_format(fmt)
    opts = opts or ExportOptions()
    seq = open_checked(seq_dir, verify)
    si = sequence_imu(seq, opts) if opts.imu and fmt in WITH_IMU else None
    with staged_output(out) as tmp:
        if fmt == "euroc":
            euroc.export(seq, tmp, opts, si)
        elif fmt == "kitti":
            kitti.export(seq, tmp, opts)
        else:
            bag.export(seq, tmp, opts, si, fmt)
        if fmt in ("euroc", "kitti"):
            info = {"source": str(Path(seq_dir).resolve()), "kind": "sequence", "format": fmt, "frames": len(seq)}
            if si is not None:
                info["imu"] = {"seed": si.seed, "noise": si.noise.to_dict(), "check": si.check}
            write_json(tmp / INFO, {**info, "provenance": provenance()}, finite=True)
    return Path(out)


def export_run(run_dir: str | Path, out: str | Path, fmt: str, opts: ExportOptions | None = None) -> Path:
    """Write a run folder's trajectory and GT in format ``fmt`` to ``out``; returns ``out``."""
    _check_format(fmt)
    opts = opts or ExportOptions()
    run_dir = Path(run_dir)
    with staged_output(out) as tmp:
        _export_run(run_dir, tmp, fmt, opts)
        if fmt in ("euroc", "kitti"):
            info = {"source": str(run_dir.resolve()), "kind": "run", "format": fmt}
            write_json(tmp / INFO, {**info, "provenance": provenance()}, finite=True)
    return Path(out)


def export_path(path: str | Path, out: str | Path, fmt: str, opts: ExportOptions | None = None) -> Path:
    """A sequence folder (``calib.json``) or a run folder (``run.json``), by what it holds."""
    p = Path(path)
    if (p / "run.json").is_file():
        return export_run(p, out, fmt, opts)
    if (p / "calib.json").is_file() or not p.exists():
        return export_sequence(p, out, fmt, opts)
    raise ExportError(f"{p}: neither a sequence (no calib.json) nor a run folder (no run.json)")


__all__ = ["FORMATS", "ExportError", "ExportOptions", "export_path", "export_run", "export_sequence"]
