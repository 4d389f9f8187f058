"""KITTI odometry layout (what ORB-SLAM3's KITTI example, pykitti and ``evo_traj kitti`` read)::

    OUT/sequences/NN/image_0/000000.png   left 8-bit grayscale images (bytes as rendered)
    OUT/sequences/NN/image_1/000000.png   right
    OUT/sequences/NN/calib.txt            P0, P1, P2, P3, Tr: 3x4 row-major each
    OUT/sequences/NN/times.txt            seconds per frame
    OUT/poses/NN.txt                      left-camera poses in the camera frame of frame 0:
                                          T_0^-1 T_k, row-major 3x4, the first one identity
    OUT/README.txt                        the conventions below

KITTI's P2/P3 are its colour cameras; our rig is one grayscale pair, so P2 = P0 and P3 = P1.
P_i = K [I | t_i] maps points of the *cam0* frame to pixels of camera i (P1's fourth column is
-fx * baseline). KITTI's Tr maps Velodyne points into cam0; we have no lidar, so Tr is the body
(= cam0) to cam0 transform, the identity.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from ...atomic import write_text
from ...conventions import invert
from ..formats import projection_matrices, write_kitti, write_times
from ..reader import Sequence
from .common import ExportError, ExportOptions, matrix_text

README = """KITTI odometry layout exported by plvo-bench.
- image_0 / image_1: left / right rectified 8-bit grayscale images.
- calib.txt: P0..P3 and Tr, 3x4 row-major. The rig is one grayscale pair, so P2 = P0 and P3 = P1.
  P_i maps cam0-frame points to camera i's pixels (OpenCV pixel centres); P1[0,3] = -fx * baseline.
  Tr (KITTI: Velodyne -> cam0) is the identity: there is no lidar; the body frame is cam0.
- times.txt: frame timestamps in seconds.
- poses/NN.txt: left-camera poses T_0^-1 T_k in the camera frame of the first frame (identity first),
  OpenCV camera axes (x right, y down, z forward), row-major 3x4.
"""


def kitti_frame(poses: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Poses expressed in the frame of ``origin`` (the GT pose of frame 0); a pose equal to
    ``origin`` becomes the identity exactly (``inv(T) @ T`` leaves 1e-16 residues)."""
    poses = np.asarray(poses, np.float64)
    rel = np.einsum("ij,njk->nik", invert(origin), poses)
    rel[np.all(poses == origin, axis=(1, 2))] = np.eye(4)
    return rel


def calib_text(seq: Sequence) -> str:
    P0, P1 = projection_matrices(seq.rig)
    mats = {"P0": P0, "P1": P1, "P2": P0, "P3": P1, "Tr": np.eye(4)[:3]}
    return "".join(f"{k}: {matrix_text(M)}\n" for k, M in mats.items())


def sequence_dir(out: Path, opts: ExportOptions) -> Path:
    return out / "sequences" / f"{opts.kitti_sequence:02d}"


def poses_file(out: Path, opts: ExportOptions) -> Path:
    return out / "poses" / f"{opts.kitti_sequence:02d}.txt"


def export(seq: Sequence, out: Path, opts: ExportOptions, si: object = None) -> None:
    d = sequence_dir(out, opts)
    for cam, src in (("image_0", "left"), ("image_1", "right")):
        (d / cam).mkdir(parents=True)
        for i in range(len(seq)):
            shutil.copyfile(seq.layout.image(src, i), d / cam / f"{i:06d}.png")
    write_text(d / "calib.txt", calib_text(seq))
    write_times(d / "times.txt", seq.timestamps)
    poses_file(out, opts).parent.mkdir(parents=True)
    write_kitti(poses_file(out, opts), kitti_frame(seq.poses_left, seq.poses_left[0]))
    write_text(out / "README.txt", README)


def check_same_frames(gt_t: np.ndarray, est_t: np.ndarray, what: str) -> None:
    """KITTI poses carry no stamps: an estimate must have a pose at every GT frame."""
    if len(gt_t) != len(est_t) or not np.allclose(gt_t, est_t, rtol=0, atol=1e-6):
        raise ExportError(
            f"{what}: KITTI poses have no timestamps, so the estimate needs one pose per GT frame "
            f"({len(est_t)} poses for {len(gt_t)} frames)"
        )
