"""Trajectories written by outside systems (TUM, KITTI or EuRoC files): reading them into the
sequence's world frame and scoring them with the evaluation of built-in runs.

:func:`evaluate_external` is :func:`plvo_bench.eval.trajectory.evaluate_trajectory` (what
``runs.runner`` computes for every built-in run, on the same files read back) plus the
sections a trajectory cannot fill (matches, stereo lines, tracking status, timing) as null,
never a measured 0, so every report prints '-' there. The run folder is written by
:mod:`plvo_bench.runs.external`.

Input frames: ``world`` (poses are T_world_cam0 in the sequence's world, as in its
``poses_left.tum``) or ``first`` (poses relative to the first camera, the KITTI convention and
what SLAM systems write: ``T_world = T_world_gt0 @ T``). Default: ``first`` for KITTI, ``world``
otherwise. KITTI files carry no stamps: one pose per frame of the sequence is required.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from evo.core.trajectory import PoseTrajectory3D

from ..conventions import quat_xyzw_to_rotmat
from ..dataset import formats
from ..dataset.reader import Sequence
from ..errors import PlvoError
from . import trajectory as tr

TRAJ_FORMATS = ("tum", "kitti", "euroc")
FRAMES = ("world", "first")


class ExternalError(PlvoError):
    pass


# ----------------------------------------------------------------------------- reading


def guess_format(path: Path) -> str:
    """By the file's name: ``.csv`` EuRoC, ``.kitti`` or a KITTI ``NN.txt`` KITTI, else TUM."""
    name = path.name.lower()
    if name.endswith(".csv"):
        return "euroc"
    if name.endswith(".kitti") or (name[:-4].isdigit() and name.endswith(".txt")):
        return "kitti"
    return "tum"


def read_euroc_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """EuRoC / ASL pose csv: 'ns, p xyz, q wxyz[, ...]' per row, '#' header (evo's euroc reader)."""
    ts, poses = [], []
    for k, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        parts = line.split(",")
        try:
            v = [float(x) for x in parts[:8]]
        except ValueError:
            raise ExternalError(f"{path}: line {k}: not a number") from None
        if len(v) < 8 or not np.all(np.isfinite(v)):
            raise ExternalError(f"{path}: line {k}: expected 'timestamp_ns, px, py, pz, qw, qx, qy, qz' (8+ values)")
        q = np.array([v[5], v[6], v[7], v[4]])
        if abs(np.linalg.norm(q) - 1.0) > 1e-6:
            raise ExternalError(f"{path}: line {k}: quaternion not of unit norm")
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = quat_xyzw_to_rotmat(q), v[1:4]
        ts.append(v[0] / 1e9)
        poses.append(T)
    if not ts:
        raise ExternalError(f"{path}: no poses")
    return np.array(ts), np.array(poses)


def read_trajectory(path: Path, fmt: str, seq: Sequence) -> tuple[np.ndarray, np.ndarray]:
    """(timestamps s, poses (N, 4, 4)) as the file states them (frame not yet applied)."""
    if not path.is_file():
        raise ExternalError(f"{path}: trajectory file not found")
    if fmt == "tum":
        return formats.read_tum(path)
    if fmt == "euroc":
        return read_euroc_csv(path)
    poses = formats.read_kitti(path)
    if len(poses) != len(seq):
        raise ExternalError(
            f"{path}: {len(poses)} KITTI poses for a sequence of {len(seq)} frames "
            "(KITTI poses have no timestamps: one per frame is needed)"
        )
    return np.asarray(seq.timestamps, np.float64).copy(), poses


def default_frame(fmt: str) -> str:
    return "first" if fmt == "kitti" else "world"


def to_world(poses: np.ndarray, frame: str, T_world_first: np.ndarray) -> np.ndarray:
    """Poses of ``frame`` (module docstring) as T_world_cam0."""
    if frame not in FRAMES:
        raise ExternalError(f"frame: expected one of {', '.join(FRAMES)}, got {frame!r}")
    if frame == "world":
        return np.asarray(poses, np.float64)
    return np.einsum("ij,njk->nik", T_world_first, np.asarray(poses, np.float64))


@dataclass
class ExternalEvaluation:
    metrics: dict  # the evaluation part of metrics.json (the built-in keys)
    frames: list[dict]  # one frames.csv row per sequence frame: index, timestamp, has_pose, ape_m
    ape: dict  # APE series: {"timestamps": (N,), "errors": (N,) m}


def evaluate_external(
    gt: PoseTrajectory3D, est: PoseTrajectory3D, seq: Sequence, align: str = "none"
) -> ExternalEvaluation:
    traj = tr.evaluate_trajectory(gt, est, align=align)
    series = traj.pop("ape_series")
    ape_at = dict(zip(np.round(series["timestamps"], 9).tolist(), series["errors"].tolist()))
    rows: list[dict[str, Any]] = []
    for i, t in enumerate(np.asarray(seq.timestamps, np.float64)):
        e = ape_at.get(round(float(t), 9))
        rows.append({"index": i, "timestamp": float(t), "has_pose": int(e is not None), "ape_m": e})
    n_pose = sum(r["has_pose"] for r in rows)
    metrics: dict[str, Any] = {
        "trajectory": traj,
        "matching": {"points": None, "lines": None, "gt_evaluated": False, "n_pairs": 0},
        "stereo_lines": None,
        "tracking": {
            "n_frames": len(seq),
            "frames_tracked_pct": None,  # the system's own tracking state is not in the file
            "frames_with_pose_pct": 100.0 * n_pose / len(seq),
            "n_fallback": None,
        },
        "timing": {"mean_stage_s": {}, "mean_frame_s": None, "fps": None},
    }
    return ExternalEvaluation(metrics, rows, series)
