"""A run folder's trajectories (``trajectory.tum`` and its ``gt.tum``, see runs/runner.py) in
the formats VO tools and evo read::

    euroc     OUT/trajectory.csv, OUT/gt.csv      '#timestamp [ns],p xyz,q wxyz' (EuRoC pose columns)
    kitti     OUT/results/NN.txt, OUT/poses/NN.txt  3x4 rows in the camera frame of the GT's frame 0
                                                  (the estimate is moved by the same transform, so
                                                  every APE is unchanged); one pose per GT frame
    rosbag2   OUT = a bag with /estimate/pose and /ground_truth/pose (PoseStamped, frame world)
    mcap      the same with MCAP storage
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ...atomic import write_text
from ...errors import PlvoError
from ..formats import read_tum, write_kitti
from . import bag, euroc, kitti
from .common import ExportError, ExportOptions

RUN_FILES = ("trajectory.tum", "gt.tum", "run.json")


def read_run(run_dir: Path) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """(estimate, GT) as (timestamps, poses) from a run folder."""
    missing = [f for f in RUN_FILES if not (run_dir / f).is_file()]
    if missing:
        raise ExportError(f"{run_dir}: not a run folder (missing {', '.join(missing)}; see 'plvo-bench run')")
    try:
        return read_tum(run_dir / "trajectory.tum"), read_tum(run_dir / "gt.tum")
    except PlvoError as e:
        raise ExportError(str(e)) from e


def export_run(run_dir: Path, out: Path, fmt: str, opts: ExportOptions) -> None:
    (t_est, est), (t_gt, gt) = read_run(run_dir)
    if fmt == "euroc":
        out.mkdir(parents=True)
        euroc.write_pose_csv(out / "trajectory.csv", t_est, est)
        euroc.write_pose_csv(out / "gt.csv", t_gt, gt)
    elif fmt == "kitti":
        kitti.check_same_frames(t_gt, t_est, str(run_dir / "trajectory.tum"))
        name = f"{opts.kitti_sequence:02d}.txt"
        (out / "results").mkdir(parents=True)
        (out / "poses").mkdir()
        write_kitti(out / "results" / name, kitti.kitti_frame(est, gt[0]))
        write_kitti(out / "poses" / name, kitti.kitti_frame(gt, gt[0]))
        write_text(
            out / "README.txt",
            "poses/NN.txt: GT left-camera poses in the camera frame of the first GT frame (identity first).\n"
            "results/NN.txt: the estimate moved by the same transform (T_gt0^-1 T_est), so APE is unchanged.\n",
        )
    else:
        bag.write_trajectories(out, fmt, {"/estimate/pose": (t_est, est), "/ground_truth/pose": (t_gt, gt)})
