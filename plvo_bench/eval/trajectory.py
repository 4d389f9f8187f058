"""Trajectory accuracy with evo: ATE (APE on positions) and RPE (per frame, per distance).

Alignment (the same everywhere in this project, recorded in every result):

``align='none'`` (default)
    No alignment. Every drive starts the estimate at the GT pose of frame 0, so the
    raw error is the honest one and drift is not hidden.
``align='se3'``
    Rigid Umeyama alignment over all poses (evo ``align(correct_scale=False)``,
    ``evo_ape -a``).
``align='sim3'``
    Similarity Umeyama alignment (``evo_ape -as``); only meaningful for monocular peers.

ATE is evo's APE on the translation part (metres). RPE is evo's RPE:

* per frame (delta = 1 frame): translation (m) and rotation (deg) of the relative-pose error;
* per distance (KITTI spirit): for every GT start pose, the pose whose GT path length is
  ``delta`` metres further on (evo ``all_pairs``, pairs picked on the *reference*, 10 %
  tolerance); translational error in % of the actual GT segment length and rotational
  error in deg per 100 m. A distance longer than the GT path is skipped (``None``).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from evo.core import metrics, sync
from evo.core.trajectory import PoseTrajectory3D
from evo.tools import file_interface

from ..errors import PlvoError

ALIGNMENTS = ("none", "se3", "sim3")
DEFAULT_RPE_DISTANCES = (10.0, 20.0, 50.0)
SYNC_MAX_DIFF = 1e-3  # seconds; our timestamps are written by us, so they match exactly


class EvalError(PlvoError):
    pass


@dataclass
class Stats:
    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    n: int

    @classmethod
    def of(cls, values: np.ndarray) -> "Stats":
        v = np.asarray(values, dtype=np.float64)
        if v.size == 0:
            raise EvalError("no values to compute statistics of (empty trajectory overlap?)")
        return cls(
            float(np.sqrt(np.mean(v**2))),
            float(np.mean(v)),
            float(np.median(v)),
            float(np.std(v)),
            float(np.min(v)),
            float(np.max(v)),
            int(v.size),
        )

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def to_evo(timestamps: np.ndarray, poses: np.ndarray) -> PoseTrajectory3D:
    """(N,) seconds + (N, 4, 4) T_world_cam -> evo trajectory."""
    poses = np.asarray(poses, dtype=np.float64)
    ts = np.asarray(timestamps, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) != len(ts):
        raise EvalError(f"poses must be (N, 4, 4) with N timestamps, got {poses.shape} and {ts.shape}")
    return PoseTrajectory3D(poses_se3=list(poses), timestamps=ts)


def read_tum(path: str | Path) -> PoseTrajectory3D:
    p = Path(path)
    if not p.is_file():
        raise EvalError(f"{p}: trajectory file not found (expected TUM 't x y z qx qy qz qw' lines)")
    try:
        return file_interface.read_tum_trajectory_file(str(p))
    except Exception as e:  # evo raises its own FileInterfaceException on bad rows
        raise EvalError(f"{p}: not a TUM trajectory ({e})") from e


def associate(
    gt: PoseTrajectory3D, est: PoseTrajectory3D, max_diff: float = SYNC_MAX_DIFF
) -> tuple[PoseTrajectory3D, PoseTrajectory3D]:
    try:
        ref, e = sync.associate_trajectories(gt, est, max_diff=max_diff)
    except Exception as ex:
        raise EvalError(f"cannot associate estimate with GT by timestamp ({ex})") from ex
    return ref, e


def align_est(gt: PoseTrajectory3D, est: PoseTrajectory3D, align: str) -> PoseTrajectory3D:
    if align not in ALIGNMENTS:
        raise EvalError(f"align: expected one of {', '.join(ALIGNMENTS)}, got {align!r}")
    est = copy.deepcopy(est)
    if align != "none":
        try:
            est.align(gt, correct_scale=(align == "sim3"))
        except Exception as e:  # evo GeometryException: e.g. a straight (collinear) path
            raise EvalError(f"align={align!r}: Umeyama alignment failed ({e})") from e
    return est


def ape(gt: PoseTrajectory3D, est: PoseTrajectory3D, align: str = "none") -> dict:
    """ATE = APE on the translation part. Returns stats plus the per-pose time series."""
    ref, e = associate(gt, est)
    e = align_est(ref, e, align)
    m = metrics.APE(metrics.PoseRelation.translation_part)
    m.process_data((ref, e))
    out = Stats.of(m.error).to_dict()
    out["align"] = align
    out["timestamps"] = np.asarray(ref.timestamps, dtype=np.float64)
    out["errors"] = np.asarray(m.error, dtype=np.float64)
    return out


def _path_lengths(positions: np.ndarray) -> np.ndarray:
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def rpe_frames(gt: PoseTrajectory3D, est: PoseTrajectory3D, delta: int = 1) -> dict:
    """Relative pose error between poses ``delta`` frames apart (no alignment needed)."""
    ref, e = associate(gt, est)
    out: dict = {"delta_frames": int(delta)}
    if ref.num_poses <= delta:
        return {**out, "trans_m": None, "rot_deg": None}
    for key, rel in (
        ("trans_m", metrics.PoseRelation.translation_part),
        ("rot_deg", metrics.PoseRelation.rotation_angle_deg),
    ):
        m = metrics.RPE(rel, delta=delta, delta_unit=metrics.Unit.frames, all_pairs=False)
        m.process_data((ref, e))
        out[key] = Stats.of(m.error).to_dict()
    return out


def rpe_distance(gt: PoseTrajectory3D, est: PoseTrajectory3D, delta_m: float) -> dict | None:
    """KITTI-style drift over ``delta_m`` metres of GT path; None when the path is shorter."""
    ref, e = associate(gt, est)
    lengths = _path_lengths(ref.positions_xyz)
    if lengths[-1] < delta_m:
        return None
    tol = 0.1
    try:
        pairs = metrics.id_pairs_from_delta(ref.poses_se3, delta_m, metrics.Unit.meters, tol, all_pairs=True)
    except Exception:
        return None
    if not pairs:
        return None
    seg = np.array([lengths[j] - lengths[i] for i, j in pairs])
    res = {}
    for key, rel in (("t", metrics.PoseRelation.translation_part), ("r", metrics.PoseRelation.rotation_angle_deg)):
        m = metrics.RPE(
            rel,
            delta=delta_m,
            delta_unit=metrics.Unit.meters,
            rel_delta_tol=tol,
            all_pairs=True,
            pairs_from_reference=True,
        )
        m.process_data((ref, e))
        if len(m.error) != len(seg):  # same pair rule as above; guard against evo changes
            raise EvalError(f"evo RPE returned {len(m.error)} pairs, expected {len(seg)}")
        res[key] = np.asarray(m.error)
    return {
        "delta_m": float(delta_m),
        "n_pairs": int(len(seg)),
        "trans_pct": float(np.mean(res["t"] / seg) * 100.0),
        "rot_deg_per_100m": float(np.mean(res["r"] / seg) * 100.0),
        "trans_m": Stats.of(res["t"]).to_dict(),
    }


def evaluate_trajectory(
    gt: PoseTrajectory3D, est: PoseTrajectory3D, align: str = "none", rpe_distances=DEFAULT_RPE_DISTANCES
) -> dict:
    """All trajectory numbers of one run, JSON-ready (the APE series is returned separately
    under ``ape_series`` as arrays; callers that write JSON drop or convert it)."""
    a = ape(gt, est, align)
    ref, _ = associate(gt, est)
    length = float(_path_lengths(ref.positions_xyz)[-1])
    series = {"timestamps": a.pop("timestamps"), "errors": a.pop("errors")}
    return {
        "align": align,
        "path_length_m": length,
        "n_poses": int(ref.num_poses),
        "ate": a,
        "rpe_frame": rpe_frames(gt, est, 1),
        "rpe_distance": {f"{d:g}m": rpe_distance(gt, est, d) for d in rpe_distances},
        "ape_series": series,
    }
